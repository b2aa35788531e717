"""A primitive of your own: a solid torus, written against the public ``Primitive`` contract.

It batches with other tori in a ``Union`` (one K-stacked pass, like the built-ins), mixes
with built-in primitives, and drives a ``CollisionCost`` and a ``Guide`` like any field.
The script checks what a new primitive must get right and exits non-zero otherwise:

- the distance against brute force (the nearest of thousands of points on the core
  circle: a torus is every point within ``r`` of that circle, so ``phi = dist(circle) - r``);
- the gradient against float64 central finite differences, and its unit length;
- float32 against float64, and the stacked (batched) tori against each on its own.

    python examples/custom_primitive.py
"""

from __future__ import annotations

import math

import torch

import nudge
from nudge.decoders import JointDelta, Normalizer
from nudge.world import Box, ParamCache, Primitive, RigidPose, Sphere, Union

F64 = torch.float64


def _frame(axis) -> torch.Tensor:
    """``R_world_local [3, 3]`` (float64) whose local z is the unit ``axis``."""
    z = torch.as_tensor(axis, dtype=F64)
    z = z / z.norm()
    helper = torch.tensor([1.0, 0.0, 0.0] if abs(float(z[0])) < 0.9 else [0.0, 1.0, 0.0], dtype=F64)
    x = helper - (helper @ z) * z
    x = x / x.norm()
    return torch.stack([x, torch.linalg.cross(z, x), z], dim=1)


def _norm(V: torch.Tensor) -> torch.Tensor:
    """Column norms ``[..., m, N] -> [..., 1, N]``."""
    return (V * V).sum(-2, keepdim=True).sqrt()


class Torus(Primitive):
    """Solid torus around ``axis`` through ``center``: the points within ``minor_radius`` of
    the circle of ``major_radius`` (``0 < minor_radius < major_radius``).

    Local frame: ``z = axis``. With ``rho = |p_xy|`` and ``q = (rho - R, z)``:
    ``phi = |q| - r``, ``grad = (q_rho p_xy / rho, q_z) / |q|``. Undefined gradient: on the
    axis the radial direction is local ``+x``; on the core circle ``grad`` points radially
    outward (both from a vector plus ``eps e_x`` before normalising).
    """

    batchable = True  # Union evaluates all its tori in one pass of `evaluate`
    stack_rows = (False, False)  # both parameters are [2, 1] columns: stacked to [K, 2, 1]

    def __init__(self, center, major_radius: float, minor_radius: float, axis=(0.0, 0.0, 1.0)) -> None:
        if not 0 < minor_radius < major_radius:
            raise ValueError(f"need 0 < minor_radius < major_radius, got {minor_radius!r}, {major_radius!r}")
        self.center = torch.as_tensor(center, dtype=F64)
        self.major_radius, self.minor_radius = float(major_radius), float(minor_radius)
        self.rotation = _frame(axis)  # R_world_local
        self.pose = RigidPose(self.rotation, self.center)
        Rr = torch.tensor([[self.major_radius], [self.minor_radius]], dtype=F64)
        e_x = torch.tensor([[1.0], [0.0]], dtype=F64)
        self.params = ParamCache(Rr, e_x, eps_scaled=(1,))  # e_x arrives as eps * e_x

    @staticmethod
    def evaluate(P, pose, params):
        """``P [3, N]`` world columns -> ``dist [..., 1, N]``, local gradient ``[..., 3, N]``
        (``...`` is empty for one torus, ``K`` for K stacked ones)."""
        Rr, eps_x = params.get(P.dtype, P.device)
        L = pose.to_local(P)
        XY = L[..., :2, :] + eps_x
        rho = _norm(XY)
        Q = torch.cat([rho - Rr[..., :1, :], L[..., 2:, :]], -2) + eps_x
        n = _norm(Q)
        tiny = torch.finfo(P.dtype).tiny
        g = Q / n.clamp_min(tiny)
        G = torch.cat([XY * (g[..., :1, :] / rho.clamp_min(tiny)), g[..., 1:, :]], -2)
        return n - Rr[..., 1:, :], G

    def __repr__(self) -> str:
        return f"Torus(center={self.center.tolist()}, major_radius={self.major_radius}, minor_radius={self.minor_radius})"


def brute_force(torus: Torus, points: torch.Tensor, m: int = 4096) -> torch.Tensor:
    """``dist(points, core circle) - r`` (float64) by brute force: the nearest of ``m`` points
    on the circle, then the nearest of ``m`` more spread over the two sample gaps around it
    (spacing ``4 pi / m^2`` rad: off by at most ``R pi / m^2``, 2e-8 m here)."""

    def circle(t: torch.Tensor) -> torch.Tensor:  # angles [...] -> world points [..., 3]
        ring = torch.stack([t.cos(), t.sin(), torch.zeros_like(t)], -1) * torus.major_radius
        return ring @ torus.rotation.T + torus.center

    coarse = torch.linspace(0, 2 * math.pi, m + 1, dtype=F64)[:-1]
    window = torch.linspace(-2 * math.pi / m, 2 * math.pi / m, m, dtype=F64)
    out = []
    for p in points.split(256):
        best = coarse[torch.cdist(p, circle(coarse), compute_mode="donot_use_mm_for_euclid_dist").argmin(1)]
        out.append((circle(best[:, None] + window) - p[:, None]).norm(dim=-1).amin(1))
    return torch.cat(out) - torus.minor_radius


def central_differences(sdf, points: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    """``d dist / d p [N, 3]`` of ``sdf`` by float64 central differences."""
    cols = []
    for i in range(3):
        e = torch.zeros(3, dtype=F64)
        e[i] = h
        cols.append((sdf.distance(points + e)[0] - sdf.distance(points - e)[0]) / (2 * h))
    return torch.stack(cols, -1)


def main() -> int:
    failures = []

    def check(ok: bool, what: str) -> None:
        print(f"  [{'ok' if ok else 'FAILED'}] {what}")
        if not ok:
            failures.append(what)

    tori = [Torus((0.5, 0.0, 0.42), 0.10, 0.03), Torus((0.3, 0.35, 0.3), 0.08, 0.02, axis=(1.0, 1.0, 0.0))]
    box, ball = Box((0.45, -0.35, 0.2), (0.05, 0.05, 0.05)), Sphere((0.2, -0.3, 0.6), 0.05)
    world = Union([tori[0], box, tori[1], ball])
    gen = torch.Generator().manual_seed(0)
    P = torch.rand(2000, 3, generator=gen, dtype=F64) * torch.tensor([0.8, 1.0, 0.8], dtype=F64) \
        + torch.tensor([0.0, -0.5, 0.0], dtype=F64)
    for t in tori:  # and 500 points within 2 r of each tube's surface, inside and out
        a = torch.rand(500, generator=gen, dtype=F64) * 2 * math.pi
        core = torch.stack([a.cos(), a.sin(), torch.zeros_like(a)], 1) * t.major_radius @ t.rotation.T + t.center
        P = torch.cat([P, core + (torch.rand(500, 3, generator=gen, dtype=F64) * 2 - 1) * 2 * t.minor_radius])

    print(f"distance against brute force (float64, {len(P)} points in and around the obstacles)")
    brute = [brute_force(t, P) for t in tori]
    for i, t in enumerate(tori):
        err = float((t.distance(P)[0] - brute[i]).abs().max())
        check(err < 1e-7, f"torus {i}: max |phi - brute force| = {err:.1e} m")
    ref = torch.stack(brute + [box.distance(P)[0], ball.distance(P)[0]]).amin(0)
    d, g = world.distance(P)
    err = float((d - ref).abs().max())
    check(err < 1e-7, f"union of 2 tori, a box and a sphere: max |phi - reference| = {err:.1e} m")
    inside = int((d < 0).sum())
    check(inside > 0, f"{inside} of the points are inside an obstacle (the sign is exercised)")

    print("gradient against float64 central differences (h = 1e-6)")
    for i, t in enumerate(tori):
        dt, gt = t.distance(P)
        L = (P - t.center) @ t.rotation  # local coordinates
        rho = L[:, :2].norm(dim=-1)
        smooth = (rho > 1e-3) & ((dt + t.minor_radius) > 1e-3)  # away from the axis and the core circle
        err = float((gt[smooth] - central_differences(t, P[smooth])).abs().max())
        check(err < 1e-6, f"torus {i}: max |grad - finite differences| = {err:.1e}")
        check(float((gt.norm(dim=-1) - 1).abs().max()) < 1e-12, f"torus {i}: unit gradient everywhere")
    others = torch.stack(brute + [box.distance(P)[0], ball.distance(P)[0]]).sort(0).values
    clear_winner = (others[1] - others[0]) > 1e-4
    err = float((g[clear_winner] - central_differences(world, P[clear_winner])).abs().max())
    check(err < 1e-6, f"union: max |grad - finite differences| = {err:.1e} (where one child is nearest)")

    print("float32 and batching")
    d32, g32 = world.distance(P.float())
    check(d32.dtype == torch.float32 and float((d32.double() - d).abs().max()) < 1e-6,
          "float32 points give float32 distances within 1e-6 m of float64")
    alone = torch.stack([t.distance(P)[0] for t in tori] + [box.distance(P)[0], ball.distance(P)[0]]).amin(0)
    check(float((alone - d).abs().max()) < 1e-12, "the batched tori equal each torus on its own (to rounding)")

    print("in a collision cost and a guide (Panda hand sweeping through the ring's tube)")
    robot = nudge.load_robot("panda", spheres="arm_hand")
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    norm = Normalizer.from_stats({"min": [-0.1] * 7, "max": [0.1] * 7}, "min_max")
    decoder = JointDelta(robot, normalizer=norm)
    q_t = torch.tensor([[-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78]])
    delta = torch.zeros(1, 16, 7)
    delta[..., 0] = 1.2 / 16  # sweep joint 1 through the torus
    A = norm.normalize(delta)
    kappa = nudge.calibrate_kappa(cost, decoder, A, q_t).kappa
    guide = nudge.Guide(cost, decoder, rho=0.5, kappa=kappa)
    before = float(guide.evaluate(A, q_t).cost)
    clearance_before = float(guide.evaluate(A, q_t).min_clearance)
    for k in range(10, 0, -1):  # the guide's ten updates of one chunk, as a sampler would call it
        A, _ = guide(A, q_t, step=k, num_steps=10)
    after = guide.evaluate(A, q_t)
    print(f"  cost {before:.4f} -> {float(after.cost):.4f}, "
          f"min clearance {1e3 * clearance_before:.1f} -> {1e3 * float(after.min_clearance):.1f} mm")
    check(before > 0 and float(after.cost) < 0.1 * before, "guidance lowers the cost tenfold")

    print("all checks passed" if not failures else f"{len(failures)} check(s) FAILED")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
