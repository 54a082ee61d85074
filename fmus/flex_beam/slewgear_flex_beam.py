"""FMU facade: the single flexible beam, up to 3 assumed modes (``FlexBeam.fmu``)."""

from slewgear_fmi import ComponentSlave

from slewgear.components import FlexBeamComponent


class FlexBeam(ComponentSlave):
    """Ports and physics: :class:`slewgear.components.FlexBeamComponent`."""

    component = FlexBeamComponent
