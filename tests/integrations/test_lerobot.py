"""NUDGE attached to real LeRobot policies (small configs, random weights, no downloads).

Runs in the LeRobot environment (``scripts/test_lerobot.sh``); skipped where LeRobot is
not installed. PI0's PaliGemma backbone cannot be built offline at a testable size, so
the flow-matching hook is tested on PI0's real ``sample_actions`` loop with a small
closed-form stand-in for the network inside ``denoise_step`` (see the test).
"""

from __future__ import annotations

import types

import pytest
import torch

import nudge
from nudge.decoders import EEFDelta, JointPose
from nudge.integrations.lerobot import action_normalizer, attach, state_normalizer
from nudge.world import Box

lerobot = pytest.importorskip("lerobot")
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig  # noqa: E402
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: E402

READY = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.78]
STATS = {
    "observation.state": {"min": torch.tensor(READY) - 1.0, "max": torch.tensor(READY) + 1.0},
    "action": {"min": torch.tensor(READY) - 0.5, "max": torch.tensor(READY) + 0.5},
    "observation.environment_state": {"min": -torch.ones(3), "max": torch.ones(3)},
}


def _policy(scheduler: str) -> DiffusionPolicy:
    torch.manual_seed(0)
    cfg = DiffusionConfig(
        input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
                        "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(3,))},
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        down_dims=(32, 64), horizon=16, n_action_steps=8, n_obs_steps=2,
        noise_scheduler_type=scheduler, num_inference_steps=10 if scheduler == "DDIM" else None,
        device="cpu")
    return DiffusionPolicy(cfg).eval()


def _guide(policy, w):
    robot = nudge.load_robot("panda")
    world = Box(center=(0.45, 0.0, 0.45), half_extents=(0.3, 0.3, 0.3))  # the arm is always near it
    dec = JointPose(robot, normalizer=action_normalizer(policy, STATS))
    return nudge.Guide(nudge.CollisionCost(robot, world, d_safe=0.03), dec, w=w)


def _batch():
    """One observation step, normalized, as LeRobot's processors hand it to the policy."""
    g = torch.Generator().manual_seed(1)
    return {"observation.state": 0.2 * torch.randn(2, 7, generator=g), "observation.environment_state": torch.zeros(2, 3)}


def _predict(policy, noise):
    """A fresh observation history, then one chunk (what select_action does on its first call)."""
    from lerobot.policies.utils import populate_queues

    policy.reset()
    policy._queues = populate_queues(policy._queues, _batch())
    torch.manual_seed(3)  # DDPM draws its per-step noise from the global generator
    return policy.predict_action_chunk(_batch(), noise=noise.clone())


@pytest.mark.parametrize("scheduler", ["DDIM", "DDPM"])
def test_diffusion_policy_weight_zero_is_bit_identical_and_detach_restores(scheduler):
    policy = _policy(scheduler)
    noise = torch.randn(2, 16, 7, generator=torch.Generator().manual_seed(2))
    with torch.inference_mode():
        bare = _predict(policy, noise)
        with attach(policy, _guide(policy, 0.0), state_norm=state_normalizer(policy, STATS)):
            off = _predict(policy, noise)
        with attach(policy, _guide(policy, 0.05), state_norm=state_normalizer(policy, STATS)) as att:
            on = _predict(policy, noise)
            assert att.infos and any(i.active for i in att.infos)
            expect_q = state_normalizer(policy, STATS).unnormalize(_batch()["observation.state"])
            torch.testing.assert_close(att.q_t, expect_q)
        after = _predict(policy, noise)
    assert torch.equal(bare, off)
    assert not torch.equal(bare, on)
    assert torch.equal(bare, after)
    assert type(policy.diffusion.noise_scheduler).__name__ == f"{scheduler}Scheduler"
    assert "predict_action_chunk" not in policy.__dict__ and "_nudge_attachment" not in policy.__dict__


def test_diffusion_policy_select_action_loop_with_guidance():
    policy = _policy("DDIM")
    policy.reset()
    att = attach(policy, _guide(policy, 0.05), state_norm=state_normalizer(policy, STATS))
    with torch.inference_mode():
        for _ in range(3):
            step = {"observation.state": 0.1 * torch.ones(2, 7), "observation.environment_state": torch.zeros(2, 3)}
            a = policy.select_action(step)
    assert a.shape == (2, 7) and torch.isfinite(a).all()
    assert att.q_t.shape == (2, 7)
    att.detach()
    with pytest.raises(ValueError, match="DiffusionPolicy, PI0"):
        attach(object(), _guide(policy, 0.0))


def test_pi0_sample_actions_path_with_a_stand_in_network():
    """PI0's real sample_actions loop; embed_prefix, the PaliGemma prefix pass and the
    network inside denoise_step are small stand-ins (a closed-form velocity)."""
    from lerobot.policies.pi0.modeling_pi0 import PI0Pytorch

    H, D, K = 8, 32, 10
    model = object.__new__(PI0Pytorch)
    torch.nn.Module.__init__(model)
    model.config = types.SimpleNamespace(num_inference_steps=K, chunk_size=H, max_action_dim=D, rtc_config=None)
    model.rtc_processor = None
    target = torch.zeros(1, H, D)
    target[..., :7] = action_normalizer_identity(torch.tensor(READY))

    def embed_prefix(images, img_masks, lang_tokens, lang_masks):
        return torch.zeros(2, 3, 4), torch.ones(2, 3, dtype=torch.bool), torch.zeros(2, 3, dtype=torch.bool)

    lm = types.SimpleNamespace(config=types.SimpleNamespace(_attn_implementation="eager"))
    model.embed_prefix = embed_prefix
    model.paligemma_with_expert = types.SimpleNamespace(
        paligemma=types.SimpleNamespace(language_model=lm), forward=lambda **kw: (None, None))
    model.denoise_step = lambda state, prefix_pad_masks, past_key_values, x_t, timestep: (
        (x_t - (1 - timestep.reshape(-1, 1, 1)) * 0 - target) / 1.0)
    policy = types.SimpleNamespace(model=model, config=model.config,
                                   predict_action_chunk=lambda batch: model.sample_actions(
                                       None, None, None, None, batch["observation.state"],
                                       noise=batch["noise"]))
    robot = nudge.load_robot("panda")
    world = Box(center=(0.45, 0.0, 0.45), half_extents=(0.3, 0.3, 0.3))
    guide = nudge.Guide(nudge.CollisionCost(robot, world, d_safe=0.03), JointPose(robot, action_dim=D), w=0.05)
    batch = {"observation.state": torch.tensor(READY).expand(2, 7), "noise": torch.randn(2, H, D)}
    with torch.inference_mode():
        bare = policy.predict_action_chunk(batch)
        with attach(policy, nudge.Guide(guide.cost, guide.decoder, w=0.0)):
            off = policy.predict_action_chunk(batch)
        with attach(policy, guide) as att:
            on = policy.predict_action_chunk(batch)
            assert len(att.infos) == K and all(i.active for i in att.infos)
        after = policy.predict_action_chunk(batch)
    assert torch.equal(bare, off) and torch.equal(bare, after)
    assert not torch.equal(bare, on)
    c = guide.cost
    assert float(c(on[..., :7])[0].sum()) < float(c(bare[..., :7])[0].sum())
    # EEF deltas: the IK warm start is threaded through one chunk's run and starts cold at
    # the next, so two chunks from the same observation and noise are bit-identical
    eef = nudge.Guide(guide.cost, EEFDelta(robot, action_dim=D, action_scale=0.01), w=0.05)
    with torch.inference_mode(), attach(policy, eef) as att:
        first = policy.predict_action_chunk(batch)
        states = [i.state for i in att.infos]
        second = policy.predict_action_chunk(batch)
    assert len(states) == K and all(isinstance(s, torch.Tensor) for s in states) and att.infos[0].active
    assert torch.equal(first, second) and not torch.equal(first, bare)


def action_normalizer_identity(x):
    return x


def test_lerobot_diffusion_example(monkeypatch, capsys):
    import runpy
    import sys
    from pathlib import Path

    monkeypatch.setattr(sys, "argv", ["lerobot_diffusion.py"])
    path = Path(__file__).resolve().parents[2] / "examples" / "lerobot_diffusion.py"
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(str(path), run_name="__main__")
    assert exc.value.code == 0
    out = capsys.readouterr().out
    bare = next(line for line in out.splitlines() if line.startswith("bare policy"))
    guided = next(line for line in out.splitlines() if line.startswith("with NUDGE"))
    assert int(guided.split()[2]) < int(bare.split()[2])
