"""FMI 3.0 CS + ME facade: the single flexible beam, up to 3 assumed modes (``FlexBeam.fmu``)."""

from slewgear_fmi3 import ComponentFmu3, Fmi3SlaveBase

from slewgear.components import FlexBeamComponent


class FlexBeam(ComponentFmu3, Fmi3SlaveBase):
    """Ports and physics: :class:`slewgear.components.FlexBeamComponent`."""

    component = FlexBeamComponent
