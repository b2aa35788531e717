"""The LIBERO-Object policy: sampling, guidance at weight 0, training, checkpoints, the acceptance bars.

The policy and training tests run in the core environment on a tiny synthetic dataset;
the HDF5 reader needs h5py (the closed loop: test_libero_run.py).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import nudge
from nudge.bench.libero.policy import (ACTION_DIM, HORIZON, STATE_DIM, LiberoPolicy, action_stats, state_stats,
                                       state_vector)
from nudge.bench.libero.train import DemoEpisode, TrainConfig, build_dataset, train
from nudge.bench.kit.denoiser import ChunkDenoiser
from nudge.world import Sphere

TINY = dict(steps=150, batch=64, hidden=64, depth=2, emb=32, warmup=10, save_every=75, threads=1)


def _episodes(n=6, T=24, seed=0):
    rng = np.random.default_rng(seed)
    eps = []
    for k in range(n):
        s = rng.normal(size=(T, STATE_DIM)).astype(np.float32)
        s[:, -10:] = 0.0
        s[:, -10 + k % 10] = 1.0
        a = np.tanh(s[:, :ACTION_DIM]).astype(np.float32)
        a[:, 6] = np.sign(a[:, 6])
        eps.append(DemoEpisode(k % 10, 10 + k, s, a))
    return eps


def _policy(seed=0):
    torch.manual_seed(seed)
    states, chunks = build_dataset(_episodes())
    net = ChunkDenoiser(HORIZON, ACTION_DIM, STATE_DIM, hidden=64, depth=2, emb=32)
    for p in net.out.parameters():  # a non-trivial velocity (the init zeroes the output layer)
        torch.nn.init.normal_(p, std=0.1)
    return LiberoPolicy(net, *action_stats(chunks[:, 0]), *state_stats(states)).eval()


def test_state_vector_layout():
    obs = {"robot0_eef_pos": np.array([0.1, 0.2, 0.3]), "robot0_eef_quat": np.array([0.0, 0.0, 0.0, 1.0]),
           "robot0_gripper_qpos": np.array([0.04, -0.04]), "a_pos": np.array([0.2, 0.2, 0.0]),
           "b_pos": np.array([0.1, 0.0, 0.3])}
    s = state_vector(obs, "a", "b", 3)
    assert s.shape == (STATE_DIM,) and s.dtype == np.float32
    np.testing.assert_allclose(s[:3], [0.1, 0.2, 0.3], atol=1e-7)
    np.testing.assert_allclose(s[3:9], [1, 0, 0, 0, 1, 0], atol=1e-7)   # identity rotation's two columns
    np.testing.assert_allclose(s[11:14], [0.1, 0.0, -0.3], atol=1e-7)  # target - eef
    np.testing.assert_allclose(s[14:17], [0.0, -0.2, 0.0], atol=1e-7)  # basket - eef
    assert s[17:].tolist() == [0, 0, 0, 1, 0, 0, 0, 0, 0, 0]
    stacked = {k: np.stack([v, v]) for k, v in obs.items()}
    assert state_vector(stacked, "a", "b", 3).shape == (2, STATE_DIM)
    with pytest.raises(ValueError, match="task index"):
        state_vector(obs, "a", "b", 10)


def test_sample_shapes_and_determinism():
    pol = _policy()
    s = _episodes()[0].states[:3]
    noise = torch.randn(3, HORIZON, ACTION_DIM, generator=torch.Generator().manual_seed(1))
    A = pol.sample(s, noise=noise)
    assert A.shape == (3, HORIZON, ACTION_DIM)
    assert torch.equal(A, pol.sample(s, noise=noise.clone()))
    a = pol.actions(A)
    assert a.abs().max() <= 1.0
    with pytest.raises(ValueError, match="state vectors"):
        pol.sample(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="q_t"):
        pol.sample(s, noise=noise, guide=object())


def test_guide_at_weight_zero_is_bit_identical_to_unguided():
    """A NUDGE guide with w = 0 (and rho = 0) leaves every chunk exactly as the unguided sampler's."""
    pol = _policy()
    robot = nudge.load_robot("panda").with_spheres("arm_hand")
    world = Sphere(center=(0.45, 0.0, 0.35), radius=0.08)
    dec = pol.decoder(robot)
    q = ((robot.lower_limits + robot.upper_limits) / 2).float()[None].expand(2, -1).contiguous()
    s = _episodes()[1].states[:2]
    noise = torch.randn(2, HORIZON, ACTION_DIM, generator=torch.Generator().manual_seed(2))
    base = pol.sample(s, noise=noise)
    for guide in (nudge.Guide(nudge.CollisionCost(robot, world), dec, w=0.0),
                  nudge.Guide(nudge.CollisionCost(robot, world), dec, rho=0.0, kappa=1.0)):
        assert torch.equal(pol.sample(s, noise=noise, guide=guide, q_t=q), base)
    # and a non-zero weight does act (the guide is wired in), when the chunk comes near the sphere
    far = nudge.Guide(nudge.CollisionCost(robot, Sphere(center=(0.0, 0.0, 0.0), radius=5.0)), dec, w=1.0)
    assert not torch.equal(pol.sample(s, noise=noise, guide=far, q_t=q), base)


def test_decoder_is_eef_delta_with_gripper_pass_through():
    pol = _policy()
    dec = pol.decoder(nudge.load_robot("panda").with_spheres("arm_hand"))
    assert isinstance(dec, nudge.decoders.EEFDelta)
    assert dec.action_dim == 7 and dec.arm_dims == list(range(6))
    np.testing.assert_allclose(dec.action_scale, [0.05] * 3 + [0.5] * 3)
    np.testing.assert_allclose(dec.normalizer.scale, pol.normalizer.scale)


def test_training_lowers_the_loss_and_round_trips_safetensors(tmp_path):
    pytest.importorskip("safetensors")
    out = tmp_path / "p.safetensors"
    pol = train(_episodes(), out, TrainConfig(**TINY), progress=False)
    rows = [json.loads(line) for line in open(out.with_suffix(".log.jsonl")) if '"step"' in line]
    assert rows[-1]["loss"] < rows[0]["loss"]
    assert out.with_suffix(".loss.png").exists()
    back = LiberoPolicy.load(out)
    for k in ("action_min", "action_max", "state_mean", "state_std"):
        assert torch.equal(getattr(back, k), getattr(pol, k))
    s = _episodes()[2].states[:2]
    noise = torch.randn(2, HORIZON, ACTION_DIM, generator=torch.Generator().manual_seed(3))
    assert torch.equal(back.sample(s, noise=noise), pol.sample(s, noise=noise))
    assert back.info["steps_done"] == TINY["steps"] and back.info["num_demos"] == 6
    from nudge.bench.libero.train import data_digest, write_readme

    readme = write_readme(out, back.info, "nudge bench libero-train --steps 150")
    assert "--steps 150" in readme.read_text()
    assert data_digest(_episodes()) == data_digest(_episodes()) != data_digest(_episodes(seed=1))


def test_training_is_seeded(tmp_path):
    pytest.importorskip("safetensors")
    cfg = TrainConfig(**dict(TINY, steps=20, save_every=20))
    a = train(_episodes(), tmp_path / "a.safetensors", cfg, progress=False)
    b = train(_episodes(), tmp_path / "b.safetensors", cfg, progress=False)
    assert all(torch.equal(x, y) for x, y in zip(a.net.state_dict().values(), b.net.state_dict().values()))


def test_dataset_pads_with_the_last_action():
    ep = _episodes(1, T=4)[0]
    states, chunks = build_dataset([ep])
    assert states.shape == (4, STATE_DIM) and chunks.shape == (4, HORIZON, ACTION_DIM)
    assert torch.equal(chunks[3], torch.as_tensor(ep.actions[3]).expand(HORIZON, -1))
    assert torch.equal(chunks[0, :4], torch.as_tensor(ep.actions))


def test_missing_checkpoint_says_how_to_train(tmp_path):
    pytest.importorskip("safetensors")
    with pytest.raises(FileNotFoundError, match="libero-train"):
        LiberoPolicy.load(tmp_path / "none.safetensors")


def test_hdf5_reader(tmp_path):
    """The reader takes the layout of ``nudge bench libero-demos`` (written here with its writer)."""
    pytest.importorskip("h5py")
    from nudge.bench.libero.demos import demo_path, write_episode
    from nudge.bench.libero.train import load_demos

    T = 5
    rng = np.random.default_rng(0)
    q = rng.normal(size=(T, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    obs = {"gripper_states": rng.normal(size=(T, 2)), "joint_states": rng.normal(size=(T, 7)),
           "ee_states": rng.normal(size=(T, 6)), "ee_pos": rng.normal(size=(T, 3)), "ee_ori": rng.normal(size=(T, 3)),
           "ee_quat": q, "target_pos": rng.normal(size=(T, 3)), "target_quat": q, "basket_pos": rng.normal(size=(T, 3)),
           "basket_quat": q}
    arrays = {"actions": rng.uniform(-1, 1, size=(T, 7)), "states": np.zeros((T, 110)), "robot_states": np.zeros((T, 9)),
              "rewards": np.zeros(T, np.uint8), "dones": np.zeros(T, np.uint8), "obs": obs}
    write_episode(demo_path(tmp_path, 2), "demo_12", arrays, {"nudge_init_index": 12}, {"tag": "test"})
    write_episode(demo_path(tmp_path, 2), "demo_13", arrays, {"nudge_init_index": 13}, {"tag": "test"})
    assert [e.init for e in load_demos(tmp_path)] == [12, 13]
    (ep,) = load_demos(tmp_path, inits=[12])
    assert ep.task == 2 and ep.init == 12
    np.testing.assert_allclose(ep.actions, arrays["actions"].astype(np.float32))
    raw = {"robot0_eef_pos": obs["ee_pos"], "robot0_eef_quat": q, "robot0_gripper_qpos": obs["gripper_states"],
           "t_pos": obs["target_pos"], "b_pos": obs["basket_pos"]}
    np.testing.assert_array_equal(ep.states, state_vector(raw, "t", "b", 2))


def test_acceptance_reads_the_bars_off_a_summary():
    from nudge.bench.libero.results import acceptance

    def row(key, cond, sr, cr, task=None):
        r = {"method_key": key, "condition": cond, "success": sr, "coll_rate": cr}
        return r if task is None else {**r, "task": task}

    summary = {"overall": [row("unguided", "one", 30, 20), row("nudge", "one", 44, 5), row("omniguide", "one", 40, 18),
                           row("nudge-verifier", "one", 40, 0.0)], "per_task": []}
    got = {bar: ok for bar, ok, _ in acceptance(summary)}
    assert got["one obstacle: NUDGE SR >= Unguided + 14"] and got["one obstacle: NUDGE CR <= Unguided CR / 4"]
    assert got["one obstacle: NUDGE SR >= OmniGuide-style"]
    assert got["one: NUDGE + verifier (ground truth) has no contact step"] and got["one: NUDGE + verifier SR >= NUDGE - 5"]
    summary["overall"][1] = row("nudge", "one", 43, 5.1)
    got = {bar: ok for bar, ok, _ in acceptance(summary)}
    assert not got["one obstacle: NUDGE SR >= Unguided + 14"] and not got["one obstacle: NUDGE CR <= Unguided CR / 4"]
