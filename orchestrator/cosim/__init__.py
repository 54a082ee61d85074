"""Co-simulation: the master and its coupling algorithms, results, the reference comparison.

- :mod:`.master`: :class:`Master`, the FMI life cycle and the step loop on ``t_k = t0 + k H``;
- :mod:`.coupling`: the algorithms as strategies (Jacobi, Gauss-Seidel, implicit, step
  doubling); :mod:`.exchange`: connections resolved and batched; :mod:`.energy`: the audit;
- :mod:`.stability`: the explicit-coupling step limit of a scenario;
- :mod:`.results`: ``results.csv`` and ``results.json``; :mod:`.plots`: the PNG figures;
- :mod:`.comparison`: the monolithic reference of a scenario and the signal-by-signal comparison;
- :mod:`.subcommands`: ``orchestrate run``, ``reference``, ``compare``, ``convergence``.
"""
