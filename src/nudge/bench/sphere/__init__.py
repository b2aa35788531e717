"""The sphere-manifold benchmark (SPEC section 7, paper Sec. 5.2).

A kinematic Panda moves its TCP along great circles of a sphere of radius 0.25 m; a
diffusion policy trained on obstacle-free demonstrations must keep doing so when a box
is placed inside the sphere. Modules (import them directly: importing this package, and
its torch-free :mod:`~nudge.bench.sphere.cli`, imports nothing heavy):

* :mod:`~nudge.bench.sphere.cli`: the ``nudge bench sphere*`` and ``nudge demo sphere`` commands.
* :mod:`~nudge.bench.sphere.task`: the sphere, the TCP rule, episode sampling, geodesics.
* :mod:`~nudge.bench.sphere.demos`: the 21,760 demonstrations (``nudge bench sphere-demos``).
* :mod:`~nudge.bench.sphere.policy`: the policy (the kit's denoiser), its checkpoint, guided chunk sampling.
* :mod:`~nudge.bench.sphere.train`: DDPM training on the kit's loop (``nudge bench sphere-train``).
* :mod:`~nudge.bench.sphere.methods`: every method compared, as a kit planner.
* :mod:`~nudge.bench.sphere.rollout`: batched closed-loop rollouts and the metrics.
* :mod:`~nudge.bench.sphere.contact`: the independent Bullet contact checker the metrics
  judge collisions with (never the guidance spheres).
"""
