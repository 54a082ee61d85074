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
        One entry per pair, keyed ``"A.tau -> B.tau_in"`` (only pairs whose torque and speed
        are both recorded appear), each a dict of

        ``speed``
            The speed signal ``"B.omega"``.
        ``energy_source_side`` [J]
            ``H sum tau_k omega_k``: the work A computes it delivers.
        ``energy_sink_side`` [J]
            ``H sum tau_k (omega_k + omega_k+1) / 2``: the work B absorbs.
        ``energy_error`` [J]
            Sink side minus source side: created (> 0) or destroyed by the coupling.
        ``energy_transferred`` [J]
            ``H sum |tau_k omega_k|``: the scale to judge the error by.
        ``energy_error_relative`` [1]
            ``energy_error / energy_transferred`` (0 when nothing was transferred).

    Notes
    -----
    The audit uses the recorded values at the communication points. For
    ``scenarios/single_beam_circular.json`` (implicit coupling at 1 ms with step doubling) the
    relative error over the 8 s slew is 3.0e-3 (``results.json`` of ``orchestrate run``); it
    shrinks with the step, as the coupling error does.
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
                    moved = H * np.sum(np.abs(tau[:-1] * omega[:-1]))
                    error = side_b - side_a
                    relative = error / moved if moved > 0 else 0.0
                out[f"{tl.ref_src} -> {tl.ref_dst}"] = {
                    "speed": sl.ref_src, "energy_source_side": float(side_a),
                    "energy_sink_side": float(side_b), "energy_error": float(error),
                    "energy_transferred": float(moved),
                    "energy_error_relative": float(relative)}
    return out
