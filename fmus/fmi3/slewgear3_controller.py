"""FMI 3.0 CS + ME facade: the single-beam regulator, 1 x 8 gain (``Controller.fmu``)."""

from slewgear_fmi3 import ComponentFmu3, Fmi3SlaveBase

from slewgear.components import ControllerComponent


class Controller(ComponentFmu3, Fmi3SlaveBase):
    """Ports and physics: :class:`slewgear.components.ControllerComponent`."""

    component = ControllerComponent
