"""The energy audit of a co-simulation run: what the coupling created or destroyed."""

from __future__ import annotations

import numpy as np

__all__ = ["energy_audit"]


def energy_audit(links, H: float, result) -> dict:
    """Integrated power mismatch of every torque/speed connection pair.

    A pair is a connection of unit ``N.m`` from instance A to B together with a connection of
    unit ``rad/s`` from B back to A (the drive and the beam joint). With zero-order hold, A
    computes its power as ``tau_k * omega_k`` (the speed it was given) while B absorbs
    ``tau_k`` times its own speed over the step (trapezoidal mean); the difference integrated
    over the run is the energy the coupling created or destroyed.

    Parameters
    ----------
    links : list of Link
        The master's connections (:class:`~orchestrator.cosim.exchange.Link`).
    H : float
        Communication step [s].
    result : CoSimResult
        The run.

    Returns
    -------
    dict
        ``"A.tau -> B.tau_in": {"speed": "B.omega", "energy_error": [J], "energy_b": [J]}``;
        only pairs whose three signals are recorded appear.
    """
    out = {}
    for tl in links:
        if tl.src_var.unit != "N.m":
            continue
        for sl in links:
            if sl.src == tl.dst and sl.dst == tl.src and sl.src_var.unit == "rad/s":
                tau = result.data.get(tl.ref_src)
                omega = result.data.get(sl.ref_src)
                if tau is None or omega is None or tau.size < 2:
                    continue
                with np.errstate(over="ignore", invalid="ignore"):  # a diverged run
                    side_a = H * np.sum(tau[:-1] * omega[:-1])
                    side_b = H * np.sum(tau[:-1] * 0.5 * (omega[:-1] + omega[1:]))
                out[f"{tl.ref_src} -> {tl.ref_dst}"] = {
                    "speed": sl.ref_src, "energy_source_side": float(side_a),
                    "energy_sink_side": float(side_b),
                    "energy_error": float(side_b - side_a)}
    return out
