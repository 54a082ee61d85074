"""FMU facade: the articulated two-beam structure, 2 modes per beam (``ArticulatedBeam.fmu``)."""

from slewgear_fmi import ComponentSlave

from slewgear.components import ArticulatedBeamComponent


class ArticulatedBeam(ComponentSlave):
    """Ports and physics: :class:`slewgear.components.ArticulatedBeamComponent`."""

    component = ArticulatedBeamComponent
