"""PNG figures of co-simulation results: Fig 6 / Fig 7 analogues, cases overlaid.

Uses :mod:`slewgear.figures` with the scenario's roles mapping panel signals to
``instance.variable`` columns; a scenario without roles gets a grid of its recorded signals.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slewgear import figures

__all__ = ["plot_results"]


class _Series:
    """Adapter: ``.t`` and ``.signal(name)`` over result columns, with role-based names."""

    def __init__(self, t, data, roles):
        self.t, self._data, self._map = t, data, {}
        beam, drives = roles["beam"], roles["drives"]
        single = len(drives) == 1
        for key in data:
            inst, var = key.split(".", 1)
            if inst == beam:
                self._map[var] = key
        for j, d in enumerate(drives, start=1):
            sfx = "" if single else f"[{j}]"
            for var in ("tau", "current", "N_g"):
                if f"{d}.{var}" in data:
                    self._map[var + sfx] = f"{d}.{var}"

    def signal(self, name):
        return self._data[self._map[name]] if name in self._map else np.full(self.t.shape,
                                                                             np.nan)


def plot_results(out_dir: Path, runs: dict, scenario, title: str = "") -> list[Path]:
    """Save the figures of one scenario's runs.

    Parameters
    ----------
    out_dir : Path
        Directory for the PNG files.
    runs : dict
        ``case name -> (t, data)``; the case names of the seed (``circular``, ``general``,
        ``optimal``) get the seed's line styles.
    scenario : Scenario
        For the roles and the name.
    title : str
        Figure title.

    Returns
    -------
    list of Path
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    roles = scenario.reference
    title = title or f"{scenario.name} (co-simulation, {scenario.coupling.algorithm}, " \
                     f"H = {scenario.coupling.step:g} s)"
    if roles:
        series = {case: (None, _Series(t, data, roles)) for case, (t, data) in runs.items()}
        if len(roles["drives"]) == 1:
            return [figures.plot_single_beam_cases(series, out_dir / "fig6_slew.png", title)]
        return [figures.plot_two_beam_cases(series, out_dir / "fig7_slew.png", title)]
    return [_grid(out_dir / "signals.png", runs, title)]


def _grid(path, runs, title):
    plt = figures.headless_pyplot()
    names = list(next(iter(runs.values()))[1])[:12]
    cols = 3
    rows = max(1, -(-len(names) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(13, 3.2 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        for case, (t, data) in runs.items():
            ax.plot(t, data[name], label=case)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
