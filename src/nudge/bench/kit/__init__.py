"""The benchmark kit: what every benchmark task shares, so a new task writes only what is its own.

Modules (import them directly; this package re-exports nothing):

* :mod:`~nudge.bench.kit.planner`: the one :class:`~nudge.bench.kit.planner.Planner`
  protocol every method under test implements, and :class:`~nudge.bench.kit.planner.PlannerBase`.
* :mod:`~nudge.bench.kit.executor`: :class:`~nudge.bench.kit.executor.Executor`, a list of jobs
  run in this process, in local worker processes or on Ray, with a progress bar.
* :mod:`~nudge.bench.kit.commands`: :class:`~nudge.bench.kit.commands.Command`, how a task
  exposes its ``nudge bench`` sub-commands (imported lazily, so ``--help`` stays fast).

A task is a folder ``bench/<task>/`` with a torch-free ``cli.py`` whose ``COMMANDS`` lists its
commands; one benchmark never imports another.
"""
