"""The benchmark kit: what every benchmark task shares, so a new task writes only what is its own.

Modules (import them directly; this package re-exports nothing):

* :mod:`~nudge.bench.kit.planner`: the one :class:`~nudge.bench.kit.planner.Planner`
  protocol every method under test implements, and :class:`~nudge.bench.kit.planner.PlannerBase`.
* :mod:`~nudge.bench.kit.executor`: :class:`~nudge.bench.kit.executor.Executor`, a list of jobs
  run in this process, in local worker processes or on Ray, with a progress bar.
* :mod:`~nudge.bench.kit.commands`: :class:`~nudge.bench.kit.commands.Command`, how a task
  exposes its ``nudge bench`` sub-commands (imported lazily, so ``--help`` stays fast).
* :mod:`~nudge.bench.kit.denoiser`: :class:`~nudge.bench.kit.denoiser.ChunkDenoiser`, the
  residual FiLM MLP over a flattened action chunk every task's policy is built on.
* :mod:`~nudge.bench.kit.training`: the one training loop (warm-up + cosine learning rate,
  EMA, the smoothed loss log, snapshots); a task supplies its network, loss and save.
* :mod:`~nudge.bench.kit.checkpoint`: the safetensors layout of a policy checkpoint
  (denoiser weights, the task's tensors and metadata, the training info).
* :mod:`~nudge.bench.kit.report`: machine records, markdown tables, loss plots.
* :mod:`~nudge.bench.kit.ranges`: integer ranges ``"0-4,7"`` <-> ``[0, 1, 2, 3, 4, 7]`` (torch-free).
* :mod:`~nudge.bench.kit.speed`: the scenes, camera frames, timing and result files every
  speed benchmark in ``benchmarks/`` shares.

A task is a folder ``bench/<task>/`` with a torch-free ``cli.py`` whose ``COMMANDS`` lists its
commands; one benchmark never imports another.
"""
