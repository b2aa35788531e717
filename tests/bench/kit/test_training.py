"""The kit's training loop: the learning-rate schedule, the EMA, the log, and that both tasks'
``train`` give what their own loops gave before the kit (same seed -> same losses and weights)."""

import copy
import json
import math

import numpy as np
import pytest
import torch

import nudge
from nudge.bench.kit.training import EMA, Schedule, fit, prepare


def _schedule(**kw):
    return Schedule(**{**dict(steps=1000, lr=1e-3, warmup=100, weight_decay=0.0, ema=0.999, save_every=1000), **kw})


def test_lr_warm_up_then_cosine():
    s = _schedule()
    assert s.lr_at(0) == pytest.approx(1e-5)                  # (step + 1) / warmup of lr
    assert s.lr_at(49) == pytest.approx(5e-4)
    assert s.lr_at(99) == pytest.approx(1e-3)                 # warm-up end: the full rate
    assert s.lr_at(100) == pytest.approx(1e-3)                # the cosine starts at its top
    assert s.lr_at(550) == pytest.approx(5e-4)                # halfway through the decay
    assert s.lr_at(100 + 900 // 4) == pytest.approx(1e-3 * (1 + math.cos(math.pi / 4)) / 2)
    assert s.lr_at(999) == pytest.approx(1e-3 * (1 + math.cos(math.pi * 899 / 900)) / 2)
    assert s.lr_at(1000) == 0.0 and s.lr_at(5000) == 0.0      # the end, and past it
    assert _schedule(warmup=0).lr_at(0) == pytest.approx(1e-3)


@pytest.mark.parametrize("kw, says", [(dict(steps=0), "steps"), (dict(save_every=0), "save_every"),
                                      (dict(warmup=-1), "warmup"), (dict(lr=0.0), "lr"), (dict(ema=1.0), "ema")])
def test_bad_schedule_names_the_value(kw, says):
    with pytest.raises(ValueError, match=says):
        _schedule(**kw)


def test_ema_rate_and_update():
    net = torch.nn.Linear(2, 1)
    ema = EMA(net, decay=0.5)
    assert ema.rate(0) == pytest.approx(0.1) and ema.rate(8) == pytest.approx(0.5) and ema.rate(10_000) == 0.5
    assert not any(p.requires_grad for p in ema.model.parameters())
    w0 = net.weight.detach().clone()
    with torch.no_grad():
        net.weight.add_(1.0)
    ema.update(net, 0)                                        # d = 1/10: mostly the new weights
    torch.testing.assert_close(ema.model.weight, 0.1 * w0 + 0.9 * (w0 + 1.0))
    ema.update(net, 100)                                      # d = 0.5
    torch.testing.assert_close(ema.model.weight, 0.5 * (0.1 * w0 + 0.9 * (w0 + 1.0)) + 0.5 * (w0 + 1.0))
    torch.testing.assert_close(net.weight, w0 + 1.0)          # the trained net is untouched


def test_fit_logs_snapshots_and_returns_the_ema(tmp_path):
    out, gen = prepare(tmp_path / "sub" / "m.safetensors", seed=3, threads=1)
    net = torch.nn.Linear(3, 1)
    x = torch.randn(64, 3, generator=gen)
    y = x @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
    saved = []

    def loss_fn():
        i = torch.randint(0, 64, (16,), generator=gen)
        return torch.nn.functional.mse_loss(net(x[i])[:, 0], y[i])

    info = {"what": "a line"}
    ema = fit(net, loss_fn, _schedule(steps=40, lr=0.1, warmup=4, ema=0.9, save_every=15), out, info,
              lambda w, i: saved.append((copy.deepcopy(w), dict(i))), progress=False)
    rows = [json.loads(line) for line in open(out.with_suffix(".log.jsonl"))]
    assert rows[0] == {"info": {"what": "a line"}}
    assert [r["step"] for r in rows[1:]] == list(range(2, 41, 2))        # every steps // 20
    assert rows[-1]["loss"] < rows[1]["loss"]
    assert [i["steps_done"] for _, i in saved] == [15, 30, 40] and info["final_loss"] == rows[-1]["loss"]
    assert torch.equal(saved[-1][0].weight, ema.weight) and not torch.equal(ema.weight, net.weight)
    assert out.with_suffix(".loss.png").exists()


# --------------------------------------------------------------------------------------------
# the loops as they were before the kit (bench/sphere/train.py, bench/libero/train.py), kept here
# verbatim minus logging and saving: the kit's loop must reproduce them bit for bit

def _lr_before(step, cfg):
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, p)))


def _loop_before(net, cfg, batch_loss):
    ema = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    smoothed, run = [], 0.0
    for step in range(cfg.steps):
        loss = batch_loss()
        for g in opt.param_groups:
            g["lr"] = _lr_before(step, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        with torch.no_grad():
            d = min(cfg.ema, (1 + step) / (10 + step))
            for pe, pn in zip(ema.parameters(), net.parameters()):
                pe.mul_(d).add_(pn.detach(), alpha=1 - d)
        lv = float(loss.detach())
        run = 0.98 * run + 0.02 * lv if step else lv
        smoothed.append(run)
    return ema, smoothed


def _sphere_before(robot, demos, cfg):
    from nudge.bench.kit.denoiser import ChunkDenoiser
    from nudge.bench.sphere.policy import SpherePolicy
    from nudge.bench.sphere.train import build_dataset, recovery_chunk

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    H = demos.task.horizon
    q, p_goal, dq = build_dataset(demos, H, cfg.hold)
    margin = 3 * cfg.state_noise / min(cfg.recover_steps, H)
    a_min, a_max = dq.amin(dim=(0, 1)) - margin, dq.amax(dim=(0, 1)) + margin
    net = ChunkDenoiser(horizon=H, action_dim=7, cond_dim=16, hidden=cfg.hidden, depth=cfg.depth)
    policy = SpherePolicy(robot, net, a_min, a_max, demos.task)
    lo, hi = robot.lower_limits.float(), robot.upper_limits.float()
    abar = policy.schedule.alphas_cumprod
    gen = torch.Generator().manual_seed(cfg.seed)

    def batch_loss():
        i = torch.randint(0, len(q), (cfg.batch,), generator=gen)
        tt = torch.randint(0, abar.shape[0], (cfg.batch,), generator=gen)
        eps = torch.randn(cfg.batch, H, 7, generator=gen)
        on = (torch.rand(cfg.batch, generator=gen) < cfg.noise_frac).float()[:, None]
        qb = q[i]
        qp = torch.minimum(torch.maximum(qb + on * cfg.state_noise * torch.randn(cfg.batch, 7, generator=gen), lo), hi)
        with torch.no_grad():
            x0 = policy.normalizer.normalize(recovery_chunk(dq[i], qp - qb, cfg.recover_steps)).clamp(-1, 1)
            cond = policy.features(qp, p_goal[i])
        a = abar[tt][:, None, None]
        xt = a.sqrt() * x0 + (1 - a).sqrt() * eps
        return torch.nn.functional.mse_loss(net(xt, tt, cond), eps)

    return _loop_before(net, cfg, batch_loss)


def _libero_before(episodes, cfg):
    from nudge.bench.kit.denoiser import ChunkDenoiser
    from nudge.bench.libero.policy import ACTION_DIM, HORIZON, STATE_DIM, LiberoPolicy, action_stats, state_stats
    from nudge.bench.libero.train import build_dataset, flow_loss

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    states, chunks = build_dataset(episodes)
    net = ChunkDenoiser(horizon=HORIZON, action_dim=ACTION_DIM, cond_dim=STATE_DIM, hidden=cfg.hidden,
                        depth=cfg.depth, emb=cfg.emb)
    policy = LiberoPolicy(net, *action_stats(chunks[:, 0]), *state_stats(states))
    with torch.no_grad():
        x0_all = policy.normalizer.normalize(chunks).clamp(-1, 1).float()
        cond_all = policy.features(states)
    gen = torch.Generator().manual_seed(cfg.seed)

    def batch_loss():
        i = torch.randint(0, len(states), (cfg.batch,), generator=gen)
        return flow_loss(policy.denoiser, x0_all[i], cond_all[i], gen)

    return _loop_before(net, cfg, batch_loss)


def _logged(out):
    return [(r["step"], r["loss"], r["lr"]) for r in map(json.loads, open(out.with_suffix(".log.jsonl"))) if "step" in r]


def _same_as_before(policy, out, ema, smoothed, cfg):
    assert _logged(out) == [(s + 1, smoothed[s], _lr_before(s, cfg)) for s in range(cfg.steps)]
    before, after = ema.state_dict(), policy.net.state_dict()
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)


def test_sphere_train_gives_the_losses_and_weights_of_its_loop_before_the_kit(tmp_path):
    from nudge.bench.sphere.demos import generate_demos
    from nudge.bench.sphere.task import SphereTask
    from nudge.bench.sphere.train import TrainConfig, train

    robot = nudge.load_robot("panda")
    demos = generate_demos(robot, SphereTask(), n=8, seed=1, progress=False)
    cfg = TrainConfig(steps=12, batch=16, hidden=32, depth=1, warmup=4, threads=1, save_every=6)
    ema, smoothed = _sphere_before(robot, demos, cfg)
    policy = train(robot, demos, tmp_path / "s.safetensors", cfg, progress=False)
    _same_as_before(policy, tmp_path / "s.safetensors", ema, smoothed, cfg)


def test_libero_train_gives_the_losses_and_weights_of_its_loop_before_the_kit(tmp_path):
    from nudge.bench.libero.policy import ACTION_DIM, STATE_DIM
    from nudge.bench.libero.train import DemoEpisode, TrainConfig, train

    rng = np.random.default_rng(0)
    episodes = []
    for k in range(4):
        s = rng.normal(size=(20, STATE_DIM)).astype(np.float32)
        s[:, -10:] = 0.0
        s[:, -10 + k] = 1.0
        episodes.append(DemoEpisode(k, 10 + k, s, np.tanh(s[:, :ACTION_DIM]).astype(np.float32)))
    cfg = TrainConfig(steps=12, batch=16, hidden=32, depth=2, emb=16, warmup=4, threads=1, save_every=6)
    ema, smoothed = _libero_before(episodes, cfg)
    policy = train(episodes, tmp_path / "l.safetensors", cfg, progress=False)
    _same_as_before(policy, tmp_path / "l.safetensors", ema, smoothed, cfg)
