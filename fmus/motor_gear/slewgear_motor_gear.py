"""FMU facade: DC motor + step-down gearbox + noncircular gear pair (``MotorGear.fmu``)."""

from slewgear_fmi import ComponentSlave

from slewgear.components import MotorGearComponent


class MotorGear(ComponentSlave):
    """Ports and physics: :class:`slewgear.components.MotorGearComponent`."""

    component = MotorGearComponent
