"""Numbers printed in the seed paper, as read in ``shared/spec/model.md``.

These are reference data (what the paper states), not model parameters: tests compare our
results with them and ``docs/reproduction.md`` records where they differ.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "TABLE2A_Q", "TABLE2A_R", "TABLE2B_G", "TABLE5A_Q", "TABLE5A_R", "TABLE5B_G",
    "EQ37_G", "EQ38_G", "SINGLE_GEARS", "TWO_BEAM_GEARS", "CASES",
    "TABLE2B_TOL", "TABLE5B_TOL",
]

TABLE2A_Q = np.diag([80.0, 0.001, 0.001, 0.001, 100.0, 0.001, 0.001, 0.001])
"""Table 2a state weight, single beam."""
TABLE2A_R = np.array([[100.0]])
"""Table 2a input weight, single beam."""
TABLE2B_G = np.array([[-0.8944, 0.0933, 0.0153, 0.0054, -1.1315, 0.2245, 0.0365, 0.0130]])
"""Table 2b feedback gain, single beam, paper sign (E = G (eps - eps_ref))."""
TABLE2B_TOL = 5e-4
"""Per-element tolerance pinned for reproducing Table 2b (the table's 4 decimals plus margin)."""

TABLE5A_Q = np.diag([250.0, 100, 10, 10, 10, 10, 250, 100, 10, 10, 10, 10])
"""Table 5a state weight, two beams."""
TABLE5A_R = np.diag([500.0, 500.0])
"""Table 5a input weight, two beams."""
TABLE5B_G = np.array([
    [-0.7018, -0.0547, 0.5633, 2.4793, -0.2597, 1.3766,
     -1.1214, -0.2117, 0.8029, -0.6719, 0.3141, 0.0668],
    [0.0864, -0.4439, 0.0345, 4.9427, -0.2104, -2.9872,
     -0.0844, -0.5758, 0.2477, -0.3145, 0.2148, 0.0165],
])
"""Table 5b feedback gain, two beams (rows u_1, u_2)."""
TABLE5B_TOL = 1e-2
"""Per-element tolerance pinned for reproducing Table 5b."""

EQ37_G = np.array([[-0.8942, -25.0, -349.8, -1413.7, -1.4153, -7.79999, -0.799995, 1.69999]])
"""Eq 37: the optimal integrated single-beam gain."""
EQ38_G = np.array([
    [-0.694, -0.084, -7.6, -132.3, -0.288, -26.2, -1.533, -0.355, -1.999, -1.899, 0.3, -0.399],
    [0.1332, -0.439, 4.70607, -18.799, -17.875, -236.191, -0.043, -0.741, 0.01, -0.606, -3.4,
     -0.399],
])
"""Eq 38 read column-major into 2 x 12: the optimal integrated two-beam gain."""

SINGLE_GEARS = {
    "circular": None,
    "general": (0.153083, 1.81478),
    "optimal": (0.14, 1.81692),
}
"""Single-beam hyperbolic gear parameters (c1, c2) per case; None is the 1:1 circular pair."""

TWO_BEAM_GEARS = {
    "circular": (None, None),
    "general": ((math.pi / 10, 3 * math.pi / 5), (math.pi / 22, 6 * math.pi / 11)),
    "optimal": ((0.29, 1.9), (0.134177, 1.69386)),
}
"""Two-beam gear parameters ((c11, c12), (c21, c22)) per case."""

CASES = ("circular", "general", "optimal")
"""The seed's three cases, in the order of its figures."""

FIRST_MODE_PEAK_SINGLE = {"circular": 0.1, "optimal": 0.028}
"""Fig 6(d): first-mode peak near 0.3 s."""

TWO_BEAM_REDUCTIONS = {
    ("beam1", "circular"): 0.64, ("beam1", "general"): 0.21,
    ("beam2", "circular"): 0.52, ("beam2", "general"): 0.38,
}
"""Section 5.2: reduction of mode amplitudes by the optimal design against each case."""
