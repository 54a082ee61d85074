"""FMI 3.0 CS + ME facade: the articulated two-beam structure (``ArticulatedBeam.fmu``)."""

from slewgear_fmi3 import ComponentFmu3, Fmi3SlaveBase

from slewgear.components import ArticulatedBeamComponent


class ArticulatedBeam(ComponentFmu3, Fmi3SlaveBase):
    """Ports and physics: :class:`slewgear.components.ArticulatedBeamComponent`."""

    component = ArticulatedBeamComponent
