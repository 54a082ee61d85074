"""Co-simulation: the master and its coupling algorithms, results, the reference comparison.

- :mod:`.master`: :class:`Master` (Jacobi, Gauss-Seidel, implicit coupling, step doubling);
- :mod:`.stability`: the explicit-coupling step limit of a scenario;
- :mod:`.results`: ``results.csv`` and ``results.json``; :mod:`.plots`: the PNG figures;
- :mod:`.comparison`: the monolithic reference of a scenario and the signal-by-signal comparison;
- :mod:`.subcommands`: ``orchestrate run``, ``reference``, ``compare``, ``convergence``.
"""
