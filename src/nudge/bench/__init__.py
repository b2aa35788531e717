"""Benchmarks we reproduce from the paper (SPEC section 7), one sub-package each.

* :mod:`nudge.bench.kit`: what every benchmark task shares (the planner protocol, the chunk
  denoiser, the training loop, checkpoints, reports, integer ranges, the speed-benchmark
  harness of ``benchmarks/``).
* :mod:`nudge.bench.sphere`: the sphere-manifold benchmark (paper Sec. 5.2), with its
  independent Bullet contact checker.
* :mod:`nudge.bench.libero`: LIBERO-Object with obstacles on the real simulator (the
  ``libero`` extra).

Each task is an instance of the kit; one task never imports another.
"""
