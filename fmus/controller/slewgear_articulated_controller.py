"""FMU facade: the two-beam regulator, 2 x 12 gain (``ArticulatedController.fmu``)."""

from slewgear_fmi import ComponentSlave

from slewgear.components import ArticulatedControllerComponent


class ArticulatedController(ComponentSlave):
    """Ports and physics: :class:`slewgear.components.ArticulatedControllerComponent`."""

    component = ArticulatedControllerComponent
