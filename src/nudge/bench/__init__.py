"""Benchmarks we reproduce from the paper (SPEC section 7), one sub-package each.

* :mod:`nudge.bench.sphere`: the sphere-manifold benchmark (paper Sec. 5.2).
* :mod:`nudge.bench.contact`: the independent mesh contact checker the benchmarks judge
  collisions with (never the guidance spheres).
"""
