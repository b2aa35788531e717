"""nudge.safety: the check apart from the fallback, on joint plans and on action plans."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import nudge
from nudge.baselines import rail_style
from nudge.safety import ActionHold, Fallback, JointHold, SafetyCheck, SafetyFilter, map_status
from nudge.world import Box, EmptyWorld

Q0 = torch.tensor([-0.6, 0.2, 0.0, -2.0, 0.0, 2.2, 0.78], dtype=torch.float64)
BOX = Box(center=(0.5, 0.0, 0.42), half_extents=(0.05, 0.08, 0.05))
H = 16


@pytest.fixture(scope="module")
def robot():
    return nudge.load_robot("panda", spheres="arm_hand")


def _sweep(B=1):
    """Joint paths from Q0 that swing joint 1 through the box."""
    d = torch.zeros(B, H, 7, dtype=torch.float64)
    d[..., 0] = 1.2 / H
    return Q0 + torch.cumsum(d, 1)


def _still(B=1):
    """Joint paths from Q0 that only roll the wrist, far from the box."""
    q = Q0 + torch.zeros(B, H, 7, dtype=torch.float64)
    q[..., 6] += torch.linspace(0, 0.3, H, dtype=torch.float64)
    return q


# ---- the check
def test_non_finite_joints_are_never_safe_whoever_checks(robot):
    q = torch.cat([_still(), _still()])
    q[1, 5, 2] = float("nan")
    everything_is_fine = SafetyCheck(robot, checker=lambda p, q0: torch.ones(p.shape[0], dtype=torch.bool))
    per_step = SafetyCheck(robot, checker=lambda p, q0: torch.ones(p.shape[:2], dtype=torch.bool))
    world = SafetyCheck(robot, BOX, margin=0.01)
    for check in (everything_is_fine, per_step, world):
        got = check.check(q, Q0.expand(2, 7))
        assert got.step_ok[0].all() and not got.step_ok[1, 5] and got.step_ok[1, :5].all()
        assert got.safe.tolist() == [True, False] and "rows [1]: non-finite joints" in got.reason
        assert check.is_safe(q, Q0.expand(2, 7)).tolist() == [True, False]
    q_t = Q0.expand(2, 7).clone()
    q_t[0, 0] = float("inf")  # a non-finite start makes its whole row unsafe
    assert not world.check(_still(2), q_t).step_ok[0].any()


def test_the_checker_is_never_asked_about_non_finite_joints(robot):
    def finite_only(p, q0):  # a checker that assumes finite input (an FK or an SDF query would)
        assert torch.isfinite(p).all() and torch.isfinite(q0).all(), "the checker was given non-finite joints"
        return torch.ones(p.shape[:2], dtype=torch.bool)

    check = SafetyCheck(robot, checker=finite_only)
    q = _still(3)
    q[1, 5, 2] = float("nan")
    q_t = Q0.expand(3, 7).clone()
    q_t[2, 0] = float("inf")
    got = check.check(q, q_t)
    assert got.step_ok[0].all() and got.step_ok[1, :5].all() and got.step_ok[1, 6:].all()
    assert not got.step_ok[1, 5] and not got.step_ok[2].any()
    assert got.safe.tolist() == [True, False, False] and got.reason == "rows [1, 2]: non-finite joints"


def test_a_world_without_a_map_refuses_everything(robot):
    gone = SafetyCheck(robot, EmptyWorld("server down"), margin=0.01)
    got = gone.check(_still(2), Q0.expand(2, 7))
    assert not got.step_ok.any() and got.reason == "no map: server down"
    # a world that is simply empty (no reason) is a map with no obstacle
    assert SafetyCheck(robot, EmptyWorld(), margin=0.01).is_safe(_still(2), Q0.expand(2, 7)).all()
    assert map_status(BOX) == "" and map_status(EmptyWorld("x")) == "x"


def test_checker_results_are_checked(robot):
    q = _still(2)
    with pytest.raises(TypeError, match=r"checker returned None: it must return a bool tensor of shape \(2,\)"):
        SafetyCheck(robot, checker=lambda p, q0: None).check(q, Q0.expand(2, 7))
    with pytest.raises(ValueError, match="bool tensor"):
        SafetyCheck(robot, checker=lambda p, q0: torch.ones(3)).check(q, Q0.expand(2, 7))
    with pytest.raises(ValueError, match="exactly one"):
        SafetyCheck(robot)


# ---- the fallback
def test_rail_style_is_the_filter_with_the_papers_settings(robot):
    rail = rail_style(robot, BOX, margin=0.01)
    assert rail.fallback == Fallback("backup", JointHold()) and not rail.safety_check.relative
    plans = torch.cat([_still(), _sweep()])
    out, verdict = rail.verify(plans, Q0.expand(2, 7))
    ref, v_ref = SafetyFilter(robot, BOX, margin=0.01).verify(plans, Q0.expand(2, 7))
    assert torch.equal(out, ref) and verdict.safe.tolist() == v_ref.safe.tolist() == [True, False]
    assert torch.equal(out[1], Q0.expand(H, 7)) and "rows [1]: clearance below the margin" in verdict.reason


def test_hold_definitions_and_their_errors():
    hold = ActionHold(keep=[6], initial=[0, 0, 0, 0, 0, 0, -1.0])
    step = torch.tensor([[0.1, 0.2, 0.3, 0.0, 0.0, 0.1, 1.0]])
    assert hold.after(step).tolist() == [[0, 0, 0, 0, 0, 0, 1.0]]
    assert hold.now(torch.zeros(2, 7), None).tolist() == [[0, 0, 0, 0, 0, 0, -1.0]] * 2
    assert torch.equal(JointHold().now(Q0[None], step), Q0[None])
    with pytest.raises(ValueError, match="zero outside keep"):
        ActionHold(keep=[6], initial=[0.1, 0, 0, 0, 0, 0, -1.0])
    with pytest.raises(ValueError, match="initial="):
        ActionHold(keep=[6]).now(torch.zeros(1, 7), None)
    with pytest.raises(ValueError, match="fallback must be one of"):
        Fallback("stop")
    with pytest.raises(ValueError, match="nudge.safety.Hold"):
        Fallback("backup", hold=object())


# ---- LIBERO's ChunkFilter policy in action space, expressed with the API
class ChunkFilterPolicy:
    """The action-space fallback of the LIBERO benchmark's ChunkFilter, written out on numpy
    arrays as that filter does it (a rejected chunk -> the unexecuted tail of the last
    accepted chunk, then hold: zero deltas, the gripper as last commanded; ``prefix``: the
    steps before the first unsafe one, then hold), for the comparison below."""

    def __init__(self, fallback: str, exec_steps: int) -> None:
        self.fallback, self.k = fallback, exec_steps
        self.backup, self.gripper = None, -1.0

    def __call__(self, actions: np.ndarray, step_ok: np.ndarray) -> np.ndarray:
        k, n_ok = self.k, int(np.cumprod(step_ok).sum())
        if step_ok.all():
            rest = actions[k:]
            self.backup = rest.copy() if len(rest) else None
            self.gripper = float(actions[k - 1, 6])
            return actions
        hold = np.zeros_like(actions)
        hold[:, 6] = self.gripper
        if self.fallback == "prefix" and n_ok > 0:
            hold[:n_ok] = actions[:n_ok]
            hold[n_ok:, 6] = actions[n_ok - 1, 6]
            rest = actions[k:n_ok]
            self.backup = rest.copy() if len(rest) else None
        elif self.backup is not None:
            n = min(len(self.backup), len(hold))
            hold[:n] = self.backup[:n]
            hold[n:, 6] = self.backup[n - 1, 6]
            rest = self.backup[k:]
            self.backup = rest if len(rest) else None
        self.gripper = float(hold[k - 1, 6])
        return hold


def toy_action_decoder(A: torch.Tensor, q_t: torch.Tensor):
    """Actions ``[B, H, 7]``: six joint deltas (0.1 rad per unit, joints 1-6) and a gripper
    command (ignored) -> joints ``[B, H, 7]``."""
    d = torch.zeros_like(A)
    d[..., :6] = 0.1 * A[..., :6]
    return q_t[:, None] + torch.cumsum(d, 1), None


@pytest.mark.parametrize("mode", ["backup", "prefix"])
def test_libero_chunk_filter_policy_is_expressible_on_action_plans(robot, mode):
    k = 5
    hold = ActionHold(keep=[6], initial=[0, 0, 0, 0, 0, 0, -1.0])
    filt = SafetyFilter(robot, BOX, margin=0.02, substeps=2, relative=True, fallback=mode, hold=hold,
                        decoder=toy_action_decoder)
    ref = ChunkFilterPolicy(mode, k)
    gen = torch.Generator().manual_seed(0)
    q_t, backup, executed, kinds = Q0[None], None, 0, set()
    for _ in range(40):
        A = 0.3 * torch.randn(1, H, 7, generator=gen, dtype=torch.float64)
        A[..., 0] += float(torch.rand(1, generator=gen)) * 3.0 - 0.5  # toward the box (up to 0.25 rad per step)
        A[..., 6] = torch.where(torch.rand(1, H, generator=gen) < 0.5, -1.0, 1.0).double()
        out, verdict = filt.verify(A, q_t, executed, backup)
        expect = ref(A[0].numpy(), verdict.step_ok[0].numpy())
        np.testing.assert_array_equal(out[0].numpy(), expect)
        n_ok = int(verdict.step_ok.long().cumprod(1).sum())
        from_backup = not bool(verdict.safe) and (mode == "backup" or n_ok == 0)
        kinds.add((bool(verdict.safe), n_ok, from_backup and bool(out[..., :6].any())))
        backup, executed = verdict.backup, k
        q_t = toy_action_decoder(out, q_t)[0][:, k - 1]  # the robot runs the first k actions
    assert any(s for s, _, _ in kinds) and any(not s and n > 0 for s, n, _ in kinds)
    assert any(tail for _, _, tail in kinds), "a rejected chunk ran the last accepted chunk's tail"
    # the joints may come from the caller instead of a decoder
    bare = SafetyFilter(robot, BOX, margin=0.02, relative=True, fallback=mode, hold=hold)
    again, _ = bare.verify(A, q_t, 0, None, path=toy_action_decoder(A, q_t)[0])
    assert torch.equal(again, filt.verify(A, q_t, 0, None)[0])
    with pytest.raises(ValueError, match="path="):
        bare.verify(A, q_t)
    with pytest.raises(ValueError, match="max_step"):
        SafetyFilter(robot, BOX, hold=hold, max_step=0.1)
