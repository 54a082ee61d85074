"""The value exchange of a co-simulation: connections resolved to instances, batched get/set.

:class:`Exchange` turns a scenario's connections and recorded outputs into instance indices and
FMU variables once, groups the value references so that each exchange is one ``getReal`` /
``setReal`` call per instance and type, and knows the Gauss-Seidel order of the instances
(:func:`gauss_seidel_order`).
"""

from __future__ import annotations

import numpy as np

from ..errors import CoSimulationError
from ..fmu.slave import ValueBatch

__all__ = ["Link", "Exchange", "gauss_seidel_order"]


class Link:
    """One connection resolved to instance indices and variables."""

    __slots__ = ("src", "src_var", "dst", "dst_var", "ref_src", "ref_dst")

    def __init__(self, src, src_var, dst, dst_var, ref_src, ref_dst):
        self.src, self.src_var, self.dst, self.dst_var = src, src_var, dst, dst_var
        self.ref_src, self.ref_dst = ref_src, ref_dst


def gauss_seidel_order(names, units, links, strict: bool) -> list[int]:
    """Instances without direct feedthrough first, then the others in dependency order.

    Parameters
    ----------
    names : list of str
        Instance names.
    units : list of FmuUnit
        Their FMUs (``has_feedthrough`` from the declared output dependencies).
    links : list of Link
        The connections.
    strict : bool
        Raise on an algebraic loop (Gauss-Seidel cannot break it); otherwise append the
        instances of the loop in index order.

    Raises
    ------
    CoSimulationError
        With ``strict``, for an algebraic loop between direct-feedthrough instances.
    """
    n = len(names)
    feed = [u.has_feedthrough for u in units]
    first = [i for i in range(n) if not feed[i]]
    rest = [i for i in range(n) if feed[i]]
    edges = {i: set() for i in rest}
    for link in links:
        if link.src in edges and link.dst in edges and link.src != link.dst:
            edges[link.dst].add(link.src)
    order = []
    while edges:
        ready = [i for i in rest if i in edges and not (edges[i] - set(order))]
        if not ready:
            if strict:
                loop = ", ".join(names[i] for i in edges)
                raise CoSimulationError(f"algebraic loop between direct-feedthrough "
                                        f"instances {loop}: use 'implicit' coupling")
            order.extend(sorted(edges))
            break
        for i in ready:
            order.append(i)
            del edges[i]
    return first + order


def _groups(items):
    """(instance, variable, position) -> [(instance, batch, positions)] by instance, type."""
    out = {}
    for inst, var, pos in items:
        vars_, poss = out.setdefault((inst, var.type), ([], []))
        vars_.append(var)
        poss.append(pos)
    return [(inst, ValueBatch(vars_), np.array(poss)) for (inst, _), (vars_, poss) in out.items()]


class Exchange:
    """Connections and recorded outputs of a scenario, resolved and batched.

    Parameters
    ----------
    scenario : Scenario
        Its ``connections`` and ``outputs``.
    names : list of str
        Instance names, in the master's order.
    units : list of FmuUnit
        Their FMUs.
    """

    def __init__(self, scenario, names, units):
        index = {n: i for i, n in enumerate(names)}
        self.links = []
        for conn in scenario.connections:
            i, j = index[conn.source], index[conn.target]
            self.links.append(Link(i, units[i].variable(conn.source_var), j,
                                   units[j].variable(conn.target_var),
                                   f"{conn.source}.{conn.source_var}",
                                   f"{conn.target}.{conn.target_var}"))
        self._state_weights = np.array(
            [0.5 if units[k.src].description.dependencies.get(k.src_var.name, None) == []
             else 1.0 for k in self.links])
        self.recorded = []
        for ref in scenario.outputs:
            inst, var = ref.split(".", 1)
            self.recorded.append((index[inst], units[index[inst]].variable(var), ref))
        self._sources = _groups((k.src, k.src_var, n) for n, k in enumerate(self.links))
        self._targets = _groups((k.dst, k.dst_var, n) for n, k in enumerate(self.links))
        self._record = _groups((i, v, n) for n, (i, v, _) in enumerate(self.recorded))
        # settle(): one read per instance of everything linked from it or recorded
        n_inst = len(names)
        self._feeds = [units[i].has_feedthrough for i in range(n_inst)]
        full = {i: [] for i in range(n_inst)}
        for k in self.links:
            if k.src_var not in full[k.src]:
                full[k.src].append(k.src_var)
        for i, v, _ in self.recorded:
            if v not in full[i]:
                full[i].append(v)
        self._full = {}
        for i, vars_ in full.items():
            by_type = {}
            for v in vars_:
                by_type.setdefault(v.type, []).append(v)
            self._full[i] = [(ValueBatch(vs), np.array([vars_.index(v) for v in vs], dtype=int))
                             for vs in by_type.values()]
        self._full_size = {i: len(vars_) for i, vars_ in full.items()}
        self._link_at = [(k.src, full[k.src].index(k.src_var)) for k in self.links]
        self._record_at = [(i, full[i].index(v)) for i, v, _ in self.recorded]
        self._snapshot = None
        self._into = {}
        for dst in {k.dst for k in self.links}:
            into = [k for k in self.links if k.dst == dst]
            self._into[dst] = (_groups((k.src, k.src_var, m) for m, k in enumerate(into)),
                               _groups((k.dst, k.dst_var, m) for m, k in enumerate(into)),
                               len(into))
        self._into_full = {}  # the same sources as positions in settle()'s reads
        for dst, (sources, _, _) in self._into.items():
            self._into_full[dst] = [(inst, np.array([full[inst].index(v)
                                                     for v in batch.variables]), pos)
                                    for inst, batch, pos in sources]

    def state_link_weights(self) -> np.ndarray:
        """0.5 for a link whose source output has no direct feedthrough, 1 for the others."""
        return self._state_weights

    @staticmethod
    def _gather(slaves, plan, size) -> np.ndarray:
        values = np.empty(size)
        for inst, batch, pos in plan:
            values[pos] = slaves[inst].read(batch)
        return values

    def _scatter(self, slaves, plan, values) -> None:
        self._snapshot = None
        for inst, batch, pos in plan:
            slaves[inst].write(batch, values[pos])

    def invalidate(self) -> None:
        """Forget the values read by :meth:`settle` (an instance stepped or was restored)."""
        self._snapshot = None

    def settle(self, slaves, order) -> None:
        """Bring the direct-feedthrough instances' inputs up to date and read every value once.

        In the master's order, each instance with direct feedthrough gets its inputs from the
        values read so far (one set per instance and type), then everything linked from or
        recorded of each instance is read in one call per instance and type. Until an
        instance steps, is restored or gets inputs, :meth:`outputs` and :meth:`record` answer
        from these values without calling the FMUs.
        """
        read = {}

        def values_of(i):
            if i not in read:
                row = np.empty(self._full_size[i])
                for batch, at in self._full[i]:
                    row[at] = slaves[i].read(batch)
                read[i] = row
            return read[i]

        for i in order:
            if self._feeds[i] and i in self._into:
                sources, targets, n = self._into[i]
                vals = np.empty(n)
                for inst, at, pos in self._into_full[i]:
                    vals[pos] = values_of(inst)[at]
                for inst, batch, pos in targets:
                    slaves[inst].write(batch, vals[pos])
            values_of(i)
        links = np.array([read[i][j] for i, j in self._link_at])
        record = [read[i][j] for i, j in self._record_at]
        self._snapshot = (links, record)

    def outputs(self, slaves) -> np.ndarray:
        """The source value of every link, in link order."""
        if self._snapshot is not None:
            return self._snapshot[0].copy()
        return self._gather(slaves, self._sources, len(self.links))

    def set_inputs(self, slaves, values) -> None:
        """Set every link's target to ``values`` (link order)."""
        self._scatter(slaves, self._targets, np.asarray(values, dtype=float))

    def pull_inputs(self, slaves, dst: int) -> None:
        """Set the inputs of instance ``dst`` from the current outputs it is connected to."""
        if dst in self._into:
            sources, targets, n = self._into[dst]
            self._scatter(slaves, targets, self._gather(slaves, sources, n))

    def sweep(self, slaves, order) -> None:
        """One Gauss-Seidel pass over the inputs, without stepping."""
        for i in order:
            self.pull_inputs(slaves, i)

    def record(self, slaves) -> list[float]:
        """The recorded outputs, in the scenario's order."""
        if self._snapshot is not None:
            return list(self._snapshot[1])
        return self._gather(slaves, self._record, len(self.recorded)).tolist()
