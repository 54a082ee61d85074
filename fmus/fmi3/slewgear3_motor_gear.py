"""FMI 3.0 CS + ME facade: DC motor + gearbox + noncircular gear pair (``MotorGear.fmu``)."""

from slewgear_fmi3 import ComponentFmu3, Fmi3SlaveBase

from slewgear.components import MotorGearComponent


class MotorGear(ComponentFmu3, Fmi3SlaveBase):
    """Ports and physics: :class:`slewgear.components.MotorGearComponent`."""

    component = MotorGearComponent
