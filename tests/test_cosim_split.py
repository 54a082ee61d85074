"""The co-simulation split (drive torque without the inertia term + reflected inertia as a beam
input) converges to the monolithic reference at first order in the communication step.

A plain Gauss-Seidel loop over the *components* (the FMUs' insides): beam outputs at t_k ->
controller -> drive -> beam integrates [t_k, t_k + H] with its inputs held."""

import numpy as np
import pytest

from slewgear import paper, seed_loop
from slewgear.components import ControllerComponent, FlexBeamComponent, MotorGearComponent
from slewgear.reference import simulate

STATES = ("theta", "q[1]", "q[2]", "q[3]", "theta_dot", "q_dot[1]", "q_dot[2]", "q_dot[3]")


def cosim(H, t_end, drive="ideal", case="circular"):
    beam, ctl, mg = FlexBeamComponent(), ControllerComponent(), MotorGearComponent()
    if drive == "ideal":
        for name in ("Kb", "Im", "Cv"):
            mg.set(name, 0.0)
    gear = paper.SINGLE_GEARS[case]
    if gear is not None:
        mg.set("gear_law", 1)
        mg.set("c1", gear[0])
        mg.set("c2", gear[1])
    for c in (beam, ctl, mg):
        c.initialize()
    n = int(round(t_end / H))
    out = np.empty((n + 1, 8))
    for k in range(n + 1):
        x = [beam.get(s) for s in STATES]
        out[k] = x
        if k == n:
            break
        for s, v in zip(STATES, x, strict=True):
            ctl.set(s, v)
        mg.set("E", ctl.get("E"))
        mg.set("theta", x[0])
        mg.set("theta_dot", x[4])
        beam.set("tau", mg.get("tau"))
        beam.set("J_drive", mg.get("J_reflected"))
        beam.step(k * H, H)
    return np.arange(n + 1) * H, out


@pytest.mark.parametrize("drive, steps, t_end, accuracy", [
    # stiff loop (~4,300 rad/s pole): asymptotic first order needs H * 4300 << 1; the initial
    # rate spike keeps the error at 3.5 % / 1.7 % of peak at H = 40 / 20 us (measured)
    ("ideal", (4e-5, 2e-5), 0.3, None),
    # the reflected rotor inertia removes most of the stiffness: worst state within 1 % of its
    # peak at H = 0.25 ms (1.24 % at 0.5 ms, measured)
    ("dc", (2e-3, 1e-3, 5e-4, 2.5e-4), 2.0, 0.01),
], ids=["ideal-drive", "dc-drive"])
def test_first_order_convergence_to_the_reference(drive, steps, t_end, accuracy):
    ref = simulate(seed_loop("single", "circular", drive), t_end=t_end, dt_out=min(steps))
    errors = []
    for H in steps:
        t, X = cosim(H, t_end, drive)
        Xr = np.column_stack([np.interp(t, ref.t, ref.x[i]) for i in range(8)])
        err = np.max(np.abs(X - Xr), axis=0) / np.max(np.abs(ref.x), axis=1)
        errors.append(float(np.max(err)))  # worst state, relative to its peak
    ratios = [errors[i] / errors[i + 1] for i in range(len(errors) - 1)]
    assert all(1.6 < r < 2.4 for r in ratios), (errors, ratios)  # first order: 2x per halving
    if accuracy is not None:
        assert errors[-1] < accuracy


def test_sampled_coupling_is_unstable_at_1ms_for_the_ideal_drive():
    """The stiffness the spec warns about: explicit zero-order-hold coupling at H = 1 ms."""
    with np.errstate(all="ignore"):
        try:
            _, X = cosim(1e-3, 0.2)
            blew_up = not np.all(np.isfinite(X)) or np.max(np.abs(X[:, 0])) > 100
        except FloatingPointError:
            blew_up = True
    assert blew_up
