"""Integrated design: the optimisation problem of a scenario and ``orchestrate optimize``.

- :mod:`.problem`: the ``optimize`` section as a :class:`DesignProblem`;
- :mod:`.evaluation`: one design evaluation (runs on a Dask worker);
- :mod:`.evaluation_log`: the crash-safe JSON-lines log; :mod:`.optimizer`: scipy on Dask;
- :mod:`.command` and :mod:`.report`: the command and its report.
"""
