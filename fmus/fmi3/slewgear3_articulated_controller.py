"""FMI 3.0 CS + ME facade: the two-beam regulator, 2 x 12 gain (``ArticulatedController.fmu``)."""

from slewgear_fmi3 import ComponentFmu3, Fmi3SlaveBase

from slewgear.components import ArticulatedControllerComponent


class ArticulatedController(ComponentFmu3, Fmi3SlaveBase):
    """Ports and physics: :class:`slewgear.components.ArticulatedControllerComponent`."""

    component = ArticulatedControllerComponent
