"""Fixed-step integration used inside the components (and so inside the FMUs).

A co-simulation component advances over one communication step with its inputs held; a
deterministic fixed-step method makes the step a smooth, repeatable function of the inputs
(what rollback, step doubling and Newton coupling in the master rely on).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["rk4", "substeps"]


def substeps(h: float, max_step: float) -> int:
    """Number of equal substeps of at most ``max_step`` that cover ``h`` (at least 1)."""
    if not (h >= 0 and max_step > 0):
        raise ValueError(f"substeps: expected h >= 0 and max_step > 0 but found {h}, {max_step}")
    return max(1, math.ceil(h / max_step - 1e-12))


def rk4(f, t: float, x: np.ndarray, h: float, n: int = 1) -> np.ndarray:
    """Advance ``x' = f(t, x)`` by ``h`` with ``n`` classical Runge-Kutta steps.

    Parameters
    ----------
    f : callable
        ``f(t, x) -> ndarray``, the right-hand side.
    t : float
        Start time [s].
    x : ndarray
        State at ``t``.
    h : float
        Total step [s].
    n : int
        Number of equal substeps.

    Returns
    -------
    ndarray
        State at ``t + h``.

    Examples
    --------
    >>> float(rk4(lambda t, x: -x, 0.0, np.array([1.0]), 1.0, 10)[0])  # doctest: +ELLIPSIS
    0.36787...
    """
    x = np.array(x, dtype=float)
    dt = h / n
    for i in range(n):
        ti = t + i * dt
        k1 = f(ti, x)
        k2 = f(ti + 0.5 * dt, x + 0.5 * dt * k1)
        k3 = f(ti + 0.5 * dt, x + 0.5 * dt * k2)
        k4 = f(ti + dt, x + dt * k3)
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
