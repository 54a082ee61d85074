"""The monolithic reference for a scenario (``orchestrate reference``) and the comparison.

The scenario's ``reference`` section names the roles (``structure``, ``beam``, ``drives``,
``controller``); the instances must be slewgear's built-in FMUs. Their parameters build the
same components the FMUs wrap, :func:`slewgear.assembly.closed_loop_from_components` turns them
into one ODE, and the component output functions give every signal under the co-simulation's
names, so ``compare`` can match them one by one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slewgear.assembly import closed_loop_from_components, component_signals
from slewgear.components import COMPONENTS
from slewgear.reference import simulate

from ..errors import CoSimulationError
from .master import Master

__all__ = ["ReferenceRun", "component_for", "reference_for", "compare", "worst", "run_and_compare"]


@dataclass
class ReferenceRun:
    """Reference trajectory on the scenario's communication grid.

    Attributes
    ----------
    t : ndarray
        Times [s].
    data : dict
        ``"instance.variable" -> values`` for every output of the role instances.
    status : str
        ``"complete"`` or ``"incomplete"``.
    message : str
        The integrator's message.
    wall_time : float
        Integration wall time [s].
    """

    t: np.ndarray
    data: dict
    status: str
    message: str
    wall_time: float


def component_for(scenario, name):
    """The initialised component (the FMU's insides) of built-in instance ``name``.

    Raises
    ------
    CoSimulationError
        If the instance is not a built-in slewgear FMU.
    """
    inst = scenario.instances[name]
    if inst.builtin is None:
        raise CoSimulationError(f"reference: instance {name!r} is not a built-in slewgear FMU "
                                f"({inst.fmu}); the monolithic reference needs the physics")
    comp = COMPONENTS[inst.builtin]()
    for key, value in inst.parameters.items():
        comp.set(key, value)
    comp.initialize(scenario.start)
    return comp


def reference_for(scenario, rtol: float = 1e-9, atol: float = 1e-11,
                  method: str = "Radau") -> ReferenceRun:
    """Integrate the scenario's closed loop with the monolithic reference model.

    ``method``, ``rtol`` and ``atol`` go to ``scipy.integrate.solve_ivp`` (the defaults are the
    tight reference the co-simulation is checked against).

    Raises
    ------
    CoSimulationError
        If the scenario has no ``reference`` roles or a role is not a built-in FMU.
    """
    roles = scenario.reference
    if not roles:
        raise CoSimulationError(f"{scenario.source}: no 'reference' section: the monolithic "
                                f"reference needs to know which instances are beam, drives, "
                                f"controller")
    beam = component_for(scenario, roles["beam"])
    drives = [component_for(scenario, d) for d in roles["drives"]]
    controller = component_for(scenario, roles["controller"])
    loop, x0 = closed_loop_from_components(beam, drives, controller)
    span = scenario.stop - scenario.start
    res = simulate(loop, t_end=span, dt_out=scenario.coupling.step, x0=x0, method=method,
                   rtol=rtol, atol=atol)
    signals = component_signals(beam, drives, controller, res.x)
    prefix = {"beam": roles["beam"], "controller": roles["controller"]}
    prefix.update({f"drive{j + 1}": d for j, d in enumerate(roles["drives"])})
    data = {}
    for key, values in signals.items():
        role, var = key.split(":", 1)
        data[f"{prefix[role]}.{var}"] = values
    return ReferenceRun(scenario.start + res.t, data, "complete" if res.success else "incomplete",
                        res.message, res.wall_time)


def compare(t, data: dict, t_ref, ref: dict) -> dict[str, dict[str, float]]:
    """Max and RMS error of every common signal, absolute and relative to the reference peak.

    The reference is interpolated linearly at the co-simulation times (on the same grid this is
    exact).

    Returns
    -------
    dict
        ``name -> {"max_error", "rms_error", "peak", "max_error_rel_peak"}``.
    """
    out = {}
    for name, values in data.items():
        if name not in ref:
            continue
        r = np.interp(t, t_ref, ref[name])
        err = np.asarray(values, float) - r
        peak = float(np.max(np.abs(ref[name])))
        mx = float(np.max(np.abs(err))) if err.size else 0.0
        out[name] = {"max_error": mx, "rms_error": float(np.sqrt(np.mean(err**2))),
                     "peak": peak, "max_error_rel_peak": mx / peak if peak > 0 else
                     (0.0 if mx == 0 else float("inf"))}
    return out


def worst(table: dict) -> tuple[str, float]:
    """The signal with the largest max error relative to its peak, and that error."""
    name = max(table, key=lambda k: table[k]["max_error_rel_peak"])
    return name, table[name]["max_error_rel_peak"]


def run_and_compare(scenario):
    """Co-simulate ``scenario`` and compare it with its monolithic reference.

    Returns
    -------
    result : CoSimResult
    reference : ReferenceRun
    table : dict
        :func:`compare` of the two.

    Raises
    ------
    CoSimulationError
        If the master cannot be set up or the scenario has no reference roles.
    """
    result = Master(scenario).run()
    ref = reference_for(scenario)
    return result, ref, compare(result.t, result.data, ref.t, ref.data)
