"""Assemble the monolithic reference from the same components the FMUs wrap.

:func:`closed_loop_from_components` turns initialised components (a beam, one drive per joint,
a controller) into the :class:`~slewgear.closed_loop.ClosedLoop` with the same parameters;
:func:`component_signals` evaluates every component output along a reference trajectory with
the components' own output functions, so reference and co-simulation signals are comparable
name by name (``drive.tau`` is the drive torque without the inertia term in both).
"""

from __future__ import annotations

import numpy as np

from .closed_loop import ClosedLoop
from .components import (
    ArticulatedBeamComponent,
    ControllerComponent,
    FlexBeamComponent,
    MotorGearComponent,
)

__all__ = ["closed_loop_from_components", "component_signals"]


def closed_loop_from_components(beam, drives, controller) -> tuple[ClosedLoop, np.ndarray]:
    """The closed loop and initial state defined by initialised components.

    Parameters
    ----------
    beam : FlexBeamComponent or ArticulatedBeamComponent
        Initialised structure component.
    drives : sequence of MotorGearComponent
        One initialised drive per joint, in joint order.
    controller : ControllerComponent
        Initialised regulator (``ArticulatedControllerComponent`` for two joints).

    Returns
    -------
    loop : ClosedLoop
        The monolithic model.
    x0 : ndarray
        The beam's initial state.

    Raises
    ------
    ValueError
        If the pieces do not fit (joint counts, controller size).
    """
    if not isinstance(beam, FlexBeamComponent | ArticulatedBeamComponent):
        raise ValueError(f"beam: expected a beam component but found {type(beam).__name__}")
    nj = beam.structure.n_joints
    if len(drives) != nj or not all(isinstance(d, MotorGearComponent) for d in drives):
        raise ValueError(f"drives: expected {nj} MotorGear component(s) but found {len(drives)}")
    if not isinstance(controller, ControllerComponent) or controller.n_joints != nj:
        raise ValueError(f"controller: expected a {nj}-joint controller but found "
                         f"{type(controller).__name__}")
    v = controller.values
    names = controller.state_names
    n_ctl = len(names)
    s = beam.structure
    if s.n_states != n_ctl:
        # the single beam with fewer modes: gains on absent modes are dropped
        keep = [names.index(n) for n in s.state_names]
    else:
        keep = list(range(n_ctl))
    G = np.array([[v[f"G[{i},{k + 1}]"] for k in keep] for i in range(1, nj + 1)])
    ref = np.zeros(s.n_states)
    ref[:nj] = [v[n] for n in controller.reference_names]
    limit = v["E_max"] if v["E_max"] > 0 else None
    loop = ClosedLoop(s, tuple(d.motor for d in drives), tuple(d.gear for d in drives), G, ref,
                      limit)
    return loop, beam.x.copy()


def component_signals(beam, drives, controller, X: np.ndarray) -> dict[str, np.ndarray]:
    """Every component output along a trajectory of beam states.

    Parameters
    ----------
    beam, drives, controller
        Initialised components (as for :func:`closed_loop_from_components`); their state is
        overwritten.
    X : ndarray, shape (n_states, k)
        Beam states along the trajectory.

    Returns
    -------
    dict
        ``"beam:<name>"``, ``"drive<j>:<name>"`` (j from 1), ``"controller:<name>"`` -> values.
    """
    s = beam.structure
    n = s.n_dof
    rows: dict[str, list] = {}

    def put(prefix, comp):
        for name, value in comp.outputs().items():
            rows.setdefault(f"{prefix}:{name}", []).append(value)

    for k in range(X.shape[1]):
        beam.put_state(X[:, k])
        put("beam", beam)
        for name in controller.state_names:
            controller.set(name, beam.values[name] if name in beam.values else 0.0)
        put("controller", controller)
        E = [controller.get(o) for o in controller.output_names]
        for j, d in enumerate(drives):
            d.set("E", E[j])
            d.set("theta", X[j, k])
            d.set("theta_dot", X[n + j, k])
            put(f"drive{j + 1}", d)
    return {key: np.array(vals) for key, vals in rows.items()}
