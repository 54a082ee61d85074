"""FMU facade: the set-point generator, step / ramps / input shapers (``Setpoint.fmu``)."""

from slewgear_fmi import ComponentSlave

from slewgear.components import SetpointComponent


class Setpoint(ComponentSlave):
    """Ports and physics: :class:`slewgear.components.SetpointComponent`."""

    component = SetpointComponent
