"""The sphere policy: training (tiny quick mode), checkpoints, guided sampling, rollouts, metrics,
and the shipped checkpoint's acceptance numbers (SPEC section 7, issue acceptance)."""

import dataclasses
import json

import pytest

import torch

import nudge
from nudge.bench.kit.planner import Planner, PlannerBase
from nudge.bench.sphere.box_per_row import BoxPerRow
from nudge.bench.sphere.contact import BoxContactChecker
from nudge.bench.sphere.demos import generate_demos
from nudge.bench.sphere.methods import Nudge, Vanilla
from nudge.bench.sphere.policy import SpherePolicy, load_pretrained, pretrained_path
from nudge.bench.sphere.rollout import Observation, evaluate, rollout
from nudge.bench.sphere.task import SphereTask, make_episodes, solve_paths
from nudge.bench.sphere.train import TrainConfig, build_dataset, train

TASK = SphereTask()


@pytest.fixture(scope="module")
def robot():
    return nudge.load_robot("panda")


@pytest.fixture(scope="module")
def checker():
    return BoxContactChecker()


@pytest.fixture(scope="module")
def tiny(robot, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "p.safetensors"
    demos = generate_demos(robot, TASK, n=32, seed=1, progress=False)
    cfg = TrainConfig(steps=60, batch=64, hidden=32, depth=1, warmup=5, threads=1, save_every=30)
    return train(robot, demos, out, cfg, progress=False), out, demos


def test_dataset_windows_hold_at_the_goal(robot):
    demos = generate_demos(robot, TASK, n=3, seed=2, progress=False)
    q, g, dq = build_dataset(demos, 16, hold=8)
    n = [len(demos.path(i)) - 1 for i in range(3)]
    assert q.shape[0] == sum(k + 1 + 8 for k in n) and dq.shape[1:] == (16, 7)
    path = torch.as_tensor(demos.path(0))
    torch.testing.assert_close(q[0] + dq[0].sum(0), path[16])               # the window sums to q_{t+16}
    last = n[0] + 8                                                           # the final held state of path 0
    assert torch.equal(dq[last], torch.zeros(16, 7)) and torch.equal(q[last], path[-1])


def test_training_writes_checkpoint_log_and_curve(tiny):
    policy, out, _ = tiny
    rows = [json.loads(line) for line in open(out.with_suffix(".log.jsonl"))]
    losses = [r["loss"] for r in rows if "loss" in r]
    assert len(losses) == 20 and losses[-1] < 1.0     # logged every steps // 20 for short runs
    assert out.with_suffix(".loss.png").stat().st_size > 1000
    back = SpherePolicy.load(out)
    assert back.info["steps_done"] == 60 and back.task == TASK
    x = torch.randn(4, 16, 7)
    t = torch.tensor([0, 10, 50, 99])
    c = torch.randn(4, 16)
    torch.testing.assert_close(back.net(x, t, c), policy.net(x, t, c), atol=0, rtol=0)


def test_initial_loss_is_one_and_training_lowers_it(robot, tmp_path):
    demos = generate_demos(robot, TASK, n=16, seed=3, progress=False)
    cfg = TrainConfig(steps=300, batch=128, hidden=64, depth=1, warmup=10, threads=1, lr=1e-3, save_every=1000)
    train(robot, demos, tmp_path / "p.safetensors", cfg, progress=False)
    rows = [json.loads(line) for line in open(tmp_path / "p.log.jsonl") if '"step"' in line]
    assert rows[0]["loss"] > 0.5 and rows[-1]["loss"] < 0.75 * rows[0]["loss"]


def test_weight_zero_reproduces_the_unguided_sampler_exactly(tiny, robot):
    policy = tiny[0]
    ep = make_episodes(robot, TASK, 4, seed=5)
    world = BoxPerRow(ep.box_center, ep.box_half)
    guide = nudge.Guide(nudge.CollisionCost(robot, world), policy.decoder(), w=0.0)
    noise = torch.randn(4, 16, 7, generator=torch.Generator().manual_seed(0))
    a = policy.sample(ep.q_start.float(), ep.p_goal.float(), noise=noise)
    b = policy.sample(ep.q_start.float(), ep.p_goal.float(), guide=guide, noise=noise)
    assert torch.equal(a, b)


def test_every_method_sees_the_same_episodes_and_noise(tiny, robot, checker):
    """Guides at weight 0 (NUDGE rho = 0, OmniGuide-style scale 0) reproduce Vanilla's rollout exactly."""
    from nudge.bench.sphere.methods import OmniGuideStyle

    policy = tiny[0]
    ep = make_episodes(robot, TASK, 5, seed=6, checker=checker)
    ref = rollout(Vanilla(policy), ep, TASK, robot, seed=3, progress=False)
    for m in (Nudge(policy, 0.0, 1.0), OmniGuideStyle(policy, scale=0.0)):
        out = rollout(m, ep, TASK, robot, seed=3, progress=False)
        assert torch.equal(out.q, ref.q) and torch.equal(out.chunks, ref.chunks)
    other = rollout(Vanilla(policy), ep, TASK, robot, seed=4, progress=False)
    assert not torch.equal(other.q, ref.q)


def test_recovery_chunk_rejoins_the_demonstration(gen):
    from nudge.bench.sphere.train import recovery_chunk

    dq = torch.randn(3, 16, 7, generator=gen, dtype=torch.float64) * 0.03
    q = torch.randn(3, 7, generator=gen, dtype=torch.float64)
    e = torch.randn(3, 7, generator=gen, dtype=torch.float64) * 0.05
    demo = q[:, None] + dq.cumsum(1)
    new = (q + e)[:, None] + recovery_chunk(dq, e, 8).cumsum(1)
    i = torch.arange(1, 17, dtype=torch.float64)
    torch.testing.assert_close(new, demo + e[:, None] * (1 - i / 8).clamp(min=0)[None, :, None])
    torch.testing.assert_close(new[:, 7:], demo[:, 7:])               # rejoined from step 8 on


def test_missing_checkpoint_says_how_to_train(tmp_path):
    with pytest.raises(FileNotFoundError, match="nudge bench sphere-train"):
        SpherePolicy.load(tmp_path / "none.safetensors")


class _Replay(PlannerBase):
    """A planner that replays given joint paths (to test the rollout loop and the metrics)."""

    name = "replay"

    def __init__(self, paths):
        super().__init__()
        self.paths, self.t = paths, 0

    def begin(self, episodes):
        super().begin(episodes)
        self.t = 0

    def plan(self, obs, noise):
        q, p_goal = obs
        assert isinstance(obs, Observation) and q.shape == (len(self.paths), 7) and p_goal.shape == (len(q), 3)
        H = noise.shape[1]
        idx = torch.arange(self.t, self.t + H + 1).clamp(max=self.paths.shape[1] - 1)
        seg = self.paths[:, idx].float()
        self.t += TASK.exec_steps
        return seg[:, 1:] - seg[:, :-1]

    def stats(self):
        return {"replans": self.t // TASK.exec_steps}


def test_replayed_demonstrations_score_perfectly_and_boxes_on_the_path_are_contacts(robot, checker):
    from nudge.bench.sphere.task import Episodes, sample_directions

    d0, d1 = sample_directions(TASK, 6, torch.Generator().manual_seed(9))
    q, _, ok = solve_paths(robot, TASK, d0, d1)
    assert bool(ok.all())
    far = torch.tensor([[0.0, 0.0, -10.0]], dtype=torch.float64).expand(6, 3).clone()
    ep = Episodes(q[:, 0], q[:, -1], TASK.center_t() + TASK.radius * d1, far,
                  torch.full((6, 3), 0.05, dtype=torch.float64), seed=9)
    replay = _Replay(q)
    assert isinstance(replay, Planner)
    res = rollout(replay, ep, TASK, robot, progress=False)
    torch.testing.assert_close(res.q[:, :q.shape[1]].double(), q, atol=1e-5, rtol=0)
    assert res.stats == {"replans": 9}                    # 72 steps, a replan every 8
    m = evaluate(res, ep, TASK, robot, checker)["summary"]
    assert m["reach"] == 100.0 and m["success"] == 100.0 and m["on_sphere"] == 100.0
    assert m["sphere_err_cm"] < 0.05 and m["coll_ep"] == 0.0
    # put a box on the wrist of episode 0 at step 10: that episode now collides there
    ep.box_center[0] = robot.link_pose(res.q[0, 10].double(), "panda_link6")[:3, 3]
    ep.box_half[0] = 0.03
    out = evaluate(res, ep, TASK, robot, checker)
    assert out["per_episode"]["collided"][0] and not any(out["per_episode"]["collided"][1:])
    assert out["per_episode"]["first_contact"][0] <= 10
    assert out["summary"]["success"] == pytest.approx(500 / 6)


def test_rollout_clips_to_joint_limits(robot):
    class Push(PlannerBase):
        name = "push"

        def plan(self, obs, noise):
            return torch.full_like(noise, 0.5)

    ep = make_episodes(robot, TASK, 2, seed=1, boxes=False)
    res = rollout(Push(), ep, TASK, robot, progress=False)
    assert torch.equal(res.q[:, -1], robot.upper_limits.float().expand(2, 7))
    assert res.chunks.shape == (9, 2, 16, 7) and res.stats == {}
    # the commanded 0.5 rad per step is clipped to the velocity limit times the control period
    m = TASK.max_joint_step(robot)
    torch.testing.assert_close(m, torch.tensor([0.2175] * 4 + [0.261] * 3, dtype=torch.float64))
    step = res.q[:, 1] - res.q[:, 0]
    moving = res.q[:, 1] < robot.upper_limits.float()
    torch.testing.assert_close(step[moving], m.float().expand(2, 7)[moving])
    assert float((res.q.diff(dim=1) - m.float()).max()) <= 1e-6
    with pytest.raises(ValueError, match="control_period"):
        dataclasses.replace(TASK, control_period=0.0).max_joint_step(robot)


# ---- the shipped checkpoint ---------------------------------------------------------------
def test_shipped_checkpoint_is_small_and_loads():
    assert pretrained_path().stat().st_size <= 20 * 2 ** 20
    policy = load_pretrained()
    assert policy.info["num_demos"] == 21_760 and policy.task == TASK


# The acceptance runs on the benchmark's 200 test episodes (slow); the fast loop runs the
# first 24 of them with the same thresholds.
@pytest.mark.parametrize("n", [24, pytest.param(200, marks=pytest.mark.slow)])
def test_shipped_policy_obstacle_free_acceptance(robot, checker, n):
    """Obstacle-free test episodes, unguided: reach >= 80%, on-sphere >= 85%, error <= 3 cm."""
    policy = load_pretrained(robot)
    ep = make_episodes(robot, TASK, n, seed=1, boxes=False)
    m = evaluate(rollout(Vanilla(policy), ep, TASK, robot, progress=False), ep, TASK, robot, checker)["summary"]
    assert m["reach"] >= 80.0 and m["on_sphere"] >= 85.0 and m["sphere_err_cm"] <= 3.0, m


@pytest.mark.parametrize("n, n_guided", [(24, 24), pytest.param(200, 60, marks=pytest.mark.slow)])
def test_shipped_policy_collides_with_the_benchmark_boxes_and_nudge_reduces_it(robot, checker, n, n_guided):
    """With the benchmark's boxes, unguided collision episodes lie in [40%, 70%]; NUDGE at least halves them."""
    policy = load_pretrained(robot)
    ep = make_episodes(robot, TASK, n, seed=1, checker=checker)
    m = evaluate(rollout(Vanilla(policy), ep, TASK, robot, progress=False), ep, TASK, robot, checker)["summary"]
    assert 40.0 <= m["coll_ep"] <= 70.0, m
    sub = ep.subset(n_guided)
    base = evaluate(rollout(Vanilla(policy), sub, TASK, robot, progress=False), sub, TASK, robot, checker)["summary"]
    from nudge.bench.sphere.run import calibrate
    kappa = calibrate(policy, make_episodes(robot, TASK, 20, seed=2, checker=checker)).kappa
    g = evaluate(rollout(Nudge(policy, 0.07, kappa), sub, TASK, robot, progress=False), sub, TASK, robot, checker)
    assert g["summary"]["coll_ep"] < 0.5 * base["coll_ep"], (base, g["summary"])
