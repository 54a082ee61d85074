"""FMU facade: the single-beam regulator, 1 x 8 gain (``Controller.fmu``)."""

from slewgear_fmi import ComponentSlave

from slewgear.components import ControllerComponent


class Controller(ComponentSlave):
    """Ports and physics: :class:`slewgear.components.ControllerComponent`."""

    component = ControllerComponent
