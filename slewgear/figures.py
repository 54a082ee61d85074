"""Figures in the manner of the seed's Fig 3 (gear law and pitch curves) and Figs 6 / 7 (slews).

matplotlib is imported inside the functions (Agg backend), so importing :mod:`slewgear` never
needs it (the FMUs bundle this package and run with numpy and scipy only).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .gears import GearLaw, convexity, pitch_curves

__all__ = ["headless_pyplot", "plot_gear", "plot_single_beam_cases", "plot_two_beam_cases",
           "save_case_figures"]

_STYLE = {"circular": dict(color="0.35", lw=1.0, ls="-", label="#1 circular 1:1"),
          "general": dict(color="tab:blue", lw=1.3, ls="--", label="#2 general noncircular"),
          "optimal": dict(color="tab:red", lw=2.2, ls="-", label="#3 optimal integrated")}


def headless_pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_gear(law: GearLaw, path: Path, title: str = "") -> Path:
    """Save a Fig 3 analogue: (a) the ratio law, (b) both pitch curves in polar form.

    Parameters
    ----------
    law : GearLaw
        The gear pair.
    path : Path
        PNG file to write.
    title : str
        Figure title.

    Returns
    -------
    Path
        ``path``.
    """
    plt = headless_pyplot()
    pc = pitch_curves(law)
    rep = convexity(law)
    fig = plt.figure(figsize=(11, 4.2))
    ax = fig.add_subplot(1, 3, 1)
    ax.plot(np.degrees(pc["theta2"]), law.ratio(pc["theta2"]) * np.ones_like(pc["theta2"]))
    ax.set_xlabel("output angle theta2 [deg]")
    ax.set_ylabel("gear ratio N_g = theta2_dot/theta1_dot [-]")
    ax.set_title("(a) gear ratio law")
    ax.grid(True, alpha=0.3)
    for k, (key_r, key_t, name, cc) in enumerate(
            (("r1", "theta1", "driver r1(theta1)", rep.driver),
             ("r2", "theta2", "driven r2(theta2)", rep.driven))):
        axp = fig.add_subplot(1, 3, 2 + k, projection="polar")
        axp.plot(pc[key_t], pc[key_r] * 1e3, color="tab:red" if not cc.convex else "tab:blue")
        axp.plot([0, 0], [0, pc[key_r][0] * 1e3], color="0.6", lw=0.8)
        axp.plot([pc[key_t][-1]] * 2, [0, pc[key_r][-1] * 1e3], color="0.6", lw=0.8)
        verdict = "convex" if cc.convex else "NOT convex"
        axp.set_title(f"({'bc'[k]}) {name} [mm]\n{verdict}, margin {cc.margin:.3g}", fontsize=9)
    fig.suptitle(title or repr(law), fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _overlay(ax, results, name, scale=1.0):
    for case, (_, res) in results.items():
        key = next((k for k in _STYLE if case == k or str(case).endswith("_" + k)), None)
        style = dict(_STYLE[key], label=f"{_STYLE[key]['label']} ({case})") if key and \
            key != case else _STYLE.get(case, {"label": case})
        ax.plot(res.t, res.signal(name) * scale, **style)
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("time [s]")


def plot_single_beam_cases(results: dict, path: Path, title: str = "") -> Path:
    """Save a Fig 6 analogue: angle, rate, torque and the three modes, cases overlaid.

    Parameters
    ----------
    results : dict
        ``case -> (ClosedLoop, ReferenceResult)`` (or any result with ``t`` and ``signal``).
    path : Path
        PNG file to write.
    title : str
        Figure title.
    """
    plt = headless_pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    panels = [("theta", 180 / np.pi, "(a) slew angle [deg]"),
              ("theta_dot", 1.0, "(b) slew rate [rad/s]"),
              ("tau", 1.0, "(c) torque at the beam root [N.m]"),
              ("q[1]", 1.0, "(d) mode 1, q1 [m]"),
              ("q[2]", 1.0, "(e) mode 2, q2 [m]"),
              ("q[3]", 1.0, "(f) mode 3, q3 [m]")]
    for ax, (name, scale, label) in zip(axes.flat, panels, strict=True):
        _overlay(ax, results, name, scale)
        ax.set_title(label, fontsize=10)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title or "Single flexible beam, 90 deg slew")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_two_beam_cases(results: dict, path: Path, title: str = "") -> Path:
    """Save a Fig 7 analogue: angles, rates, torques and modes of both beams, cases overlaid."""
    plt = headless_pyplot()
    fig, axes = plt.subplots(5, 2, figsize=(11, 14))
    panels = [("theta[1]", 180 / np.pi, "(a) beam 1 angle [deg]"),
              ("theta[2]", 180 / np.pi, "(b) beam 2 relative angle [deg]"),
              ("theta_dot[1]", 1.0, "(c) beam 1 rate [rad/s]"),
              ("theta_dot[2]", 1.0, "(d) beam 2 rate [rad/s]"),
              ("tau[1]", 1.0, "(e) joint 1 torque [N.m]"),
              ("tau[2]", 1.0, "(f) joint 2 torque [N.m]"),
              ("q[1]", 1.0, "(g) beam 1 mode 1, q11 [m]"),
              ("q[3]", 1.0, "(h) beam 2 mode 1, q21 [m]"),
              ("q[2]", 1.0, "(i) beam 1 mode 2, q12 [m]"),
              ("q[4]", 1.0, "(j) beam 2 mode 2, q22 [m]")]
    for ax, (name, scale, label) in zip(axes.flat, panels, strict=True):
        _overlay(ax, results, name, scale)
        ax.set_title(label, fontsize=10)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title or "Articulated two-beam structure, 90 deg slews")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_case_figures(structure: str, drive: str, results: dict, out: Path) -> list[Path]:
    """Save the gear figures of every noncircular case and the overlaid slew figure.

    Parameters
    ----------
    structure : {"single", "two"}
        Which structure the results belong to.
    drive : str
        Drive name, for the titles and file names.
    results : dict
        ``case -> (ClosedLoop, ReferenceResult)``.
    out : Path
        Output directory (must exist).

    Returns
    -------
    list of Path
        The files written.
    """
    paths = []
    for case, (loop, _) in results.items():
        for j, gear in enumerate(loop.gears, start=1):
            if case == "circular":
                continue
            suffix = "" if len(loop.gears) == 1 else f"_joint{j}"
            p = out / f"fig3_gear_{structure}_{case}{suffix}.png"
            paths.append(plot_gear(gear, p, f"{structure} beam, {case} case{suffix}: {gear!r}"))
    if structure == "single":
        paths.append(plot_single_beam_cases(
            results, out / f"fig6_single_beam_{drive}.png",
            f"Single flexible beam, 90 deg slew ({drive} drive, monolithic reference)"))
    else:
        paths.append(plot_two_beam_cases(
            results, out / f"fig7_two_beam_{drive}.png",
            f"Articulated two-beam structure ({drive} drive, monolithic reference)"))
    return paths
