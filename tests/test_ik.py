"""Damped-least-squares IK, chunk IK and the implicit IK gradient (nudge.ik)."""

from __future__ import annotations

import math

import pytest
import torch

import nudge
from nudge.ik import IKConfig, IKResult, ik_pullback, solve_ik, solve_ik_sequence
from nudge.rotations import axis_angle_to_matrix

from tests.conftest import central_fd, cuda, random_q

D = torch.float64
HOME = {"panda": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        "ur5e": [0.0, -1.571, 1.571, -1.571, -1.571, 0.0]}
# Accept "solved" at 1 mm / 0.01 rad (the solver's own tolerances are 10x tighter).
POS_OK, ROT_OK = 1e-3, 1e-2


@pytest.fixture(scope="module", params=["panda", "ur5e"])
def robot(request):
    return nudge.load_robot(request.param)


@pytest.fixture(scope="module")
def ur5e():
    return nudge.load_robot("ur5e")


def solved(res: IKResult) -> torch.Tensor:
    return (res.pos_err < POS_OK) & (res.rot_err < ROT_OK)


def within_limits(robot, q: torch.Tensor) -> bool:
    lo, hi = robot.lower_limits.to(q.dtype), robot.upper_limits.to(q.dtype)
    return bool(((q >= lo) & (q <= hi)).all())


def check_errors(robot, res: IKResult, T: torch.Tensor) -> None:
    """The reported errors are those of the returned q."""
    T_q = robot.ee_pose(res.q)
    assert torch.allclose(res.pos_err, (T_q[..., :3, 3] - T[..., :3, 3]).norm(dim=-1), atol=1e-9)


def smooth_path(robot, H: int, gen: torch.Generator, amp: float = 0.3) -> torch.Tensor:
    """``[H + 1, n_q]``: a smooth joint path inside the limits (row 0 is q_t)."""
    lo, hi = robot.lower_limits.clamp(min=-math.pi), robot.upper_limits.clamp(max=math.pi)
    q0 = (lo + hi) / 2 + 0.2 * (hi - lo) * (2 * torch.rand(robot.n_q, generator=gen, dtype=D) - 1)
    t = torch.linspace(0, 1, H + 1, dtype=D)[:, None]
    a = amp * (2 * torch.rand(robot.n_q, generator=gen, dtype=D) - 1)
    ph = 2 * math.pi * torch.rand(robot.n_q, generator=gen, dtype=D)
    return (q0 + a * (torch.sin(math.pi * t + ph) - torch.sin(ph))).clamp(lo, hi)


# ------------------------------------------------------------------- success rates
def test_warm_start_success(robot, gen):
    q = random_q(robot, 300, gen)
    T = robot.ee_pose(q)
    q0 = q + 0.3 * (2 * torch.rand(q.shape, generator=gen, dtype=D) - 1)
    res = solve_ik(robot, T, q0)
    print(f"\n{robot.name} warm start (+-0.3 rad): {res.summary()}")
    assert solved(res).double().mean() >= 0.99
    assert res.converged.double().mean() >= 0.98
    assert torch.median(res.iterations.double()) <= 4
    assert within_limits(robot, res.q)
    check_errors(robot, res, T)
    assert ((res.pos_err <= 1e-4) & (res.rot_err <= 1e-3) == res.converged).all()


# Measured with this seed and IKConfig(): panda 0.830, ur5e 0.827 (docs/ik.md: 1000 targets, 0.84 / 0.83).
HOME_MIN_RATE = {"panda": 0.75, "ur5e": 0.75}


def test_home_start_success(robot, gen):
    q = random_q(robot, 300, gen)
    T = robot.ee_pose(q)
    res = solve_ik(robot, T, torch.tensor(HOME[robot.name], dtype=D))
    rate = solved(res).double().mean().item()
    print(f"\n{robot.name} from home: solved {rate:.3f}; {res.summary()}")
    assert rate >= HOME_MIN_RATE[robot.name]
    assert within_limits(robot, res.q) and torch.isfinite(res.q).all()
    check_errors(robot, res, T)


def test_unreachable_target(robot):
    home = torch.tensor(HOME[robot.name], dtype=D)
    T = robot.ee_pose(home).clone()
    T[:3, 3] += torch.tensor([2.0, 0.0, 0.0], dtype=D)  # 2 m away: out of reach
    cfg = IKConfig(max_iters=20)
    res = solve_ik(robot, T, home, cfg)
    assert torch.isfinite(res.q).all() and within_limits(robot, res.q)
    assert not bool(res.converged) and int(res.iterations) == cfg.max_iters
    assert 0.5 < float(res.pos_err) < 2.0  # out of reach, but moved towards it
    check_errors(robot, res, T)


def test_result_shapes_broadcast_and_batch_independence(robot, gen):
    q = random_q(robot, 5, gen)
    T = robot.ee_pose(q)
    home = torch.tensor(HOME[robot.name], dtype=D)
    res = solve_ik(robot, T, home)  # [5, 4, 4] targets, one [n_q] seed
    assert res.q.shape == (5, robot.n_q)
    assert res.converged.shape == res.iterations.shape == res.pos_err.shape == res.rot_err.shape == (5,)
    assert res.converged.dtype == torch.bool and res.iterations.dtype == torch.int64
    one = solve_ik(robot, T[2], home)
    assert one.q.shape == (robot.n_q,) and one.converged.shape == ()
    assert torch.allclose(one.q, res.q[2], atol=1e-9, rtol=0)
    assert torch.equal(one.iterations, res.iterations[2])
    assert "converged" in res.summary()


def test_float32(robot, gen):
    q = random_q(robot, 100, gen, dtype=torch.float32)
    T = robot.ee_pose(q)
    res = solve_ik(robot, T, q + 0.1)
    assert res.q.dtype == torch.float32 and solved(res).float().mean() >= 0.99


def test_clamp_to_limits_off_is_allowed(panda, gen):
    q = random_q(panda, 50, gen)
    res = solve_ik(panda, panda.ee_pose(q), q + 0.05, IKConfig(clamp_to_limits=False))
    assert solved(res).all()


def test_prismatic_ancestor_and_mimic_joint(gen):
    """Panda with its fingers unlocked (a prismatic joint and its mimic) and the EE on a finger."""
    robot = nudge.load_robot("panda", locked_joints={}, ee_link="panda_leftfinger")
    assert robot.n_q == 8
    q = random_q(robot, 100, gen)
    res = solve_ik(robot, robot.ee_pose(q), q + 0.1 * (2 * torch.rand(q.shape, generator=gen, dtype=D) - 1))
    assert solved(res).double().mean() >= 0.99 and within_limits(robot, res.q)
    g = torch.randn(100, 8, generator=gen, dtype=D)
    J = robot.ee_jacobian(q)
    direct = torch.linalg.solve(J @ J.transpose(-1, -2) + 0.05 ** 2 * torch.eye(6, dtype=D), J @ g[..., None])
    assert torch.allclose(ik_pullback(robot, q, g, damping=0.05), direct[..., 0], atol=1e-10)


# ------------------------------------------------------------------- sequences
@pytest.mark.parametrize("mode", ["parallel", "sequential"])
def test_sequence_tracks_smooth_path(robot, gen, mode):
    H = 50
    path = smooth_path(robot, H, gen)
    T = robot.ee_pose(path[1:])
    res = solve_ik_sequence(robot, T, path[0], mode=mode)
    print(f"\n{robot.name} sequence ({mode}): {res.summary()}")
    assert res.q.shape == (H, robot.n_q) and res.converged.shape == (H,)
    assert solved(res).all(), res.summary()
    assert within_limits(robot, res.q)
    check_errors(robot, res, T)
    steps = torch.cat([path[:1], res.q]).diff(dim=0).abs().amax(-1)
    assert steps.max() < 0.5  # no branch flips along the chunk


def test_sequential_mode_is_warm_started_from_previous_step(panda, gen):
    path = smooth_path(panda, 6, gen)
    T = panda.ee_pose(path[1:])
    seq = solve_ik_sequence(panda, T, path[0], mode="sequential")
    prev = path[0]
    for i in range(6):
        step = solve_ik(panda, T[i], prev)
        assert torch.equal(step.q, seq.q[i])
        prev = step.q


def test_sequence_warm_start_from_previous_solution(robot, gen):
    H = 50
    path = smooth_path(robot, H, gen)
    T = robot.ee_pose(path[1:])
    first = solve_ik_sequence(robot, T, path[0])
    # The next denoising step's chunk moves slightly (<= 0.02 rad per joint: a few mm).
    moved = path[1:] + 0.02 * (2 * torch.rand(robot.n_q, generator=gen, dtype=D) - 1)
    T2 = robot.ee_pose(moved.clamp(robot.lower_limits, robot.upper_limits))
    warm = solve_ik_sequence(robot, T2, path[0], q_init=first.q)
    cold = solve_ik_sequence(robot, T2, path[0])
    assert solved(warm).all() and solved(cold).all()
    assert warm.iterations.max() <= 3 and warm.iterations.max() <= cold.iterations.max()


def test_sequence_batched(robot, gen):
    B, H = 3, 8
    paths = torch.stack([smooth_path(robot, H, gen) for _ in range(B)])  # [B, H + 1, n_q]
    T = robot.ee_pose(paths[:, 1:])
    res = solve_ik_sequence(robot, T, paths[:, 0])
    assert res.q.shape == (B, H, robot.n_q) and res.pos_err.shape == (B, H)
    for b in range(B):
        one = solve_ik_sequence(robot, T[b], paths[b, 0])  # same up to batched-kernel rounding
        assert torch.allclose(one.q, res.q[b], atol=1e-9, rtol=0)
    seq = solve_ik_sequence(robot, T, paths[:, 0], mode="sequential")
    assert seq.q.shape == (B, H, robot.n_q) and solved(seq).all()
    empty = solve_ik_sequence(robot, T[:, :0], paths[:, 0])
    assert empty.q.shape == (B, 0, robot.n_q) and empty.converged.shape == (B, 0)


# ------------------------------------------------------------------- implicit gradient
def _perturbed(T: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """``T' = (p + dp, Exp(dw) R)`` for ``delta = (dp, dw)``."""
    Tp = T.clone()
    Tp[..., :3, 3] = T[..., :3, 3] + delta[:3]
    Tp[..., :3, :3] = axis_angle_to_matrix(delta[3:]) @ T[..., :3, :3]
    return Tp


def test_pullback_equals_finite_differences_of_converged_ik_ur5e(ur5e, gen):
    tight = IKConfig(tol_pos=1e-12, tol_rot=1e-12, max_iters=50)
    checked = 0
    for q in random_q(ur5e, 6, gen):
        if torch.linalg.svdvals(ur5e.ee_jacobian(q))[-1] < 0.05:
            continue  # near-singular: the FD of the solution map is ill-conditioned
        T = ur5e.ee_pose(q)
        g = torch.randn(6, generator=gen, dtype=D)
        fd = central_fd(lambda e: g @ solve_ik(ur5e, _perturbed(T, e), q, tight).q, torch.zeros(6, dtype=D))
        an = ik_pullback(ur5e, q, g, damping=1e-7)
        assert (an - fd).norm() / fd.norm() < 1e-5
        checked += 1
    assert checked >= 3


def test_pullback_equals_direct_formula_panda(panda, gen):
    q = random_q(panda, 16, gen)
    g = torch.randn(16, 7, generator=gen, dtype=D)
    J = panda.ee_jacobian(q)
    lam = 0.03
    direct = torch.linalg.inv(J @ J.transpose(-1, -2) + lam ** 2 * torch.eye(6, dtype=D)) @ J @ g[..., None]
    assert torch.allclose(ik_pullback(panda, q, g, damping=lam), direct[..., 0], rtol=1e-9, atol=1e-9)
    # lambda -> 0: the Moore-Penrose pseudo-inverse, J^{+T} g.
    pinv = torch.linalg.pinv(J).transpose(-1, -2) @ g[..., None]
    assert torch.allclose(ik_pullback(panda, q, g, damping=1e-8), pinv[..., 0], rtol=1e-5, atol=1e-6)


def test_pullback_inference_mode_float32_and_broadcast(panda, gen):
    q = random_q(panda, 4, gen)
    g = torch.randn(4, 7, generator=gen, dtype=D)
    ref = ik_pullback(panda, q, g)
    with torch.inference_mode():
        out32 = ik_pullback(panda, q.float(), g.float())
        res = solve_ik(panda, panda.ee_pose(q.float()), q.float() + 0.05)
    assert out32.dtype == torch.float32 and out32.shape == (4, 6)
    assert torch.allclose(out32.double(), ref, rtol=1e-3, atol=1e-3)
    assert solved(res).all()
    one = ik_pullback(panda, q[0], g)  # q [7] broadcast against grad_q [4, 7]
    assert one.shape == (4, 6)


@cuda
def test_cuda(panda, gen):
    q = random_q(panda, 8, gen).cuda()
    res = solve_ik(panda, panda.ee_pose(q), q + 0.1)
    assert res.q.is_cuda and solved(res).all()
    g = torch.randn(8, 7, dtype=D, device="cuda")
    assert torch.allclose(ik_pullback(panda, q, g).cpu(), ik_pullback(panda, q.cpu(), g.cpu()), atol=1e-9)


# ------------------------------------------------------------------- bad input
def test_non_finite_input_raises_naming_tensor(panda):
    q = torch.tensor(HOME["panda"], dtype=D)
    T = panda.ee_pose(q)
    bad_T = T.clone()
    bad_T[0, 3] = float("nan")
    with pytest.raises(ValueError, match="T_target contains 1 NaN/Inf"):
        solve_ik(panda, bad_T, q)
    bad_q = q.clone()
    bad_q[2] = float("inf")
    with pytest.raises(ValueError, match="q_init contains 1 NaN/Inf"):
        solve_ik(panda, T, bad_q)
    with pytest.raises(ValueError, match="T_targets contains"):
        solve_ik_sequence(panda, bad_T.expand(5, 4, 4), q)
    with pytest.raises(ValueError, match="q_t contains"):
        solve_ik_sequence(panda, T.expand(5, 4, 4), bad_q)
    with pytest.raises(ValueError, match="grad_q contains"):
        ik_pullback(panda, q, bad_q)


def test_shape_errors_name_expected_shape(panda):
    q = torch.tensor(HOME["panda"], dtype=D)
    T = panda.ee_pose(q)
    with pytest.raises(ValueError, match=r"q_init must have shape \[\.\.\., 7\]"):
        solve_ik(panda, T, q[:6])
    with pytest.raises(ValueError, match=r"T_target must have shape \[\.\.\., 4, 4\]"):
        solve_ik(panda, T[:3], q)
    with pytest.raises(ValueError, match=r"T_targets must have shape \[\.\.\., H, 4, 4\]"):
        solve_ik_sequence(panda, T, q)
    with pytest.raises(ValueError, match=r"q_init must have shape \[\.\.\., 5, 7\]"):
        solve_ik_sequence(panda, T.expand(5, 4, 4), q, q_init=q.expand(4, 7))
    with pytest.raises(ValueError, match=r"grad_q must have shape \[\.\.\., 7\]"):
        ik_pullback(panda, q, q[:6])
    with pytest.raises(ValueError, match="share dtype"):
        solve_ik(panda, T.float(), q)
    with pytest.raises(ValueError, match="rotation matri"):
        solve_ik(panda, 2.0 * T, q)
    with pytest.raises(ValueError, match="q_init seeds mode='parallel'"):
        solve_ik_sequence(panda, T.expand(5, 4, 4), q, q_init=q.expand(5, 7), mode="sequential")
    with pytest.raises(ValueError, match="unknown mode 'fast'"):
        solve_ik_sequence(panda, T.expand(5, 4, 4), q, mode="fast")
    with pytest.raises(ValueError, match="damping"):
        ik_pullback(panda, q, q, damping=0.0)


@pytest.mark.parametrize("field,value", [("max_iters", 0), ("max_iters", 2.5), ("tol_pos", 0.0),
                                         ("tol_rot", float("nan")), ("damping", -1e-3),
                                         ("error_damping", -0.1), ("rot_weight", 0.0),
                                         ("max_step", float("inf")), ("clamp_to_limits", 1)])
def test_config_validation(field, value):
    with pytest.raises(ValueError, match=f"IKConfig.{field}") as info:
        IKConfig(**{field: value})
    assert repr(value) in str(info.value)
