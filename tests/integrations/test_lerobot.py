"""NUDGE attached to real LeRobot policies (small configs, random weights, no downloads).

Runs in both LeRobot environments, 0.4.x (``scripts/test_lerobot.sh``) and 0.7.x
(``scripts/test_lerobot07.sh``); skipped where LeRobot is not installed. DiffusionPolicy
(DDIM, DDPM) is the real policy end to end. PaliGemma and SmolVLM backbones cannot be built
offline at a testable size, so PI0, PI05 and SmolVLA run their real sampling loops with
small closed-form stand-ins for the backbone pass and the network inside ``denoise_step``
(see the flow-matching section).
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

# The Panda's ready pose from its robot.yml (not tests.conftest: LeRobot's environments carry a
# site-packages package named `tests`, draccus', that shadows this folder).
READY = tuple(nudge.load_robot("panda").pose("ready").tolist())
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


# ---------------------------------------------------------------- flow matching
# PaliGemma (PI0, PI05) and SmolVLM (SmolVLA) backbones cannot be built offline at a
# testable size (their configs and weights come from the hub), so these tests run each
# class's real sample_actions loop (LeRobot 0.4: the policy's own Euler loop; 0.7: the
# shared lerobot.policies.common.flow_matching.euler_integrate, with RTC) on an instance of
# the real model class whose prefix pass and denoise_step network are small stand-ins: a
# closed-form velocity toward a fixed chunk. SmolVLA runs through its real select_action.
H, D, K = 8, 32, 10


def _stand_in(model_cls, config, rtc_processor=None):
    """An instance of ``model_cls`` (PI0Pytorch, PI05Pytorch, VLAFlowMatching) without its
    backbone: LeRobot's sample_actions runs unchanged around a closed-form denoise_step."""
    model = object.__new__(model_cls)
    torch.nn.Module.__init__(model)
    model.config = config
    model.rtc_processor = rtc_processor
    target = torch.zeros(1, H, D)
    target[..., :7] = torch.tensor(READY)

    def embed_prefix(*args, **kwargs):
        return torch.zeros(2, 3, 4), torch.ones(2, 3, dtype=torch.bool), torch.zeros(2, 3, dtype=torch.bool)

    lm = types.SimpleNamespace(config=types.SimpleNamespace(_attn_implementation="eager"))
    backbone = types.SimpleNamespace(  # LeRobot 0.4 reads paligemma.language_model, 0.7 paligemma.model.language_model
        paligemma=types.SimpleNamespace(language_model=lm, model=types.SimpleNamespace(language_model=lm)),
        gemma_expert=types.SimpleNamespace(model=lm), forward=lambda **kw: (None, None))
    model.embed_prefix = embed_prefix
    model.paligemma_with_expert = model.vlm_with_expert = backbone
    model.denoise_step = lambda prefix_pad_masks, past_key_values, x_t, timestep, state=None: x_t - target
    return model


def _flow_config(**extra):
    return types.SimpleNamespace(**{"num_inference_steps": K, "num_steps": K, "chunk_size": H, "max_action_dim": D,
                                    "rtc_config": None, "use_cache": True, **extra})


def _flow_policy(model, **call):
    """What PI0Policy / PI05Policy.predict_action_chunk do around the model, minus the backbone's inputs."""
    def predict_action_chunk(batch, **kwargs):
        tokens = torch.zeros(2, 3, dtype=torch.long)
        state = (batch["observation.state"],) if "lang_tokens" in _params(model.sample_actions) else ()  # PI0
        return model.sample_actions(None, None, tokens, tokens, *state, noise=batch["noise"], **{**call, **kwargs})
    return types.SimpleNamespace(model=model, config=model.config, predict_action_chunk=predict_action_chunk)


def _params(fn):
    import inspect

    return inspect.signature(fn).parameters


def _flow_guide(w, robot=None):
    robot = robot or nudge.load_robot("panda")
    world = Box(center=(0.45, 0.0, 0.45), half_extents=(0.3, 0.3, 0.3))
    return nudge.Guide(nudge.CollisionCost(robot, world, d_safe=0.03), JointPose(robot, action_dim=D), w=w)


def _flow_batch():
    return {"observation.state": torch.tensor(READY).expand(2, 7),
            "noise": torch.randn(2, H, D, generator=torch.Generator().manual_seed(4))}


def _bare_off_on_after(policy, batch, guide, **kw):
    with torch.inference_mode():
        bare = policy.predict_action_chunk(batch, **kw)
        with attach(policy, nudge.Guide(guide.cost, guide.decoder, w=0.0)):
            off = policy.predict_action_chunk(batch, **kw)
        with attach(policy, guide) as att:
            on = policy.predict_action_chunk(batch, **kw)
            infos = list(att.infos)
        after = policy.predict_action_chunk(batch, **kw)
    return bare, off, on, after, infos


@pytest.mark.parametrize("name", ["pi0", "pi05"])
def test_pi_sample_actions_with_a_stand_in_network(name):
    if name == "pi0":
        from lerobot.policies.pi0.modeling_pi0 import PI0Pytorch as Model
    else:
        from lerobot.policies.pi05.modeling_pi05 import PI05Pytorch as Model
    policy = _flow_policy(_stand_in(Model, _flow_config()))
    guide = _flow_guide(0.05)
    batch = _flow_batch()
    bare, off, on, after, infos = _bare_off_on_after(policy, batch, guide)
    assert torch.equal(bare, off) and torch.equal(bare, after)
    assert len(infos) == K and all(i.active for i in infos) and [i.step for i in infos] == list(range(K, 0, -1))
    assert not torch.equal(bare, on)
    c = guide.cost
    assert float(c(on[..., :7])[0].sum()) < float(c(bare[..., :7])[0].sum())
    # EEF deltas: the IK warm start is threaded through one chunk's run and starts cold at
    # the next, so two chunks from the same observation and noise are bit-identical
    robot = guide.cost.robot
    eef = nudge.Guide(guide.cost, EEFDelta(robot, action_dim=D, action_scale=0.01), w=0.05)
    with torch.inference_mode(), attach(policy, eef) as att:
        first = policy.predict_action_chunk(batch)
        states = [i.state for i in att.infos]
        second = policy.predict_action_chunk(batch)
    assert len(states) == K and all(isinstance(s, torch.Tensor) for s in states) and att.infos[0].active
    assert torch.equal(first, second) and not torch.equal(first, bare)


def _rtc(**kw):
    from lerobot.policies.rtc.configuration_rtc import RTCConfig
    from lerobot.policies.rtc.modeling_rtc import RTCProcessor

    fields = _params(RTCConfig)
    cfg = RTCConfig(enabled=True, execution_horizon=4, **{k: v for k, v in kw.items() if k in fields})
    if kw.get("mode", "guided") != "guided" and "mode" not in fields:
        pytest.skip("this LeRobot has no trained-mode real-time chunking")
    extra = {"trained_mode_supported": True} if "trained_mode_supported" in _params(RTCProcessor) else {}
    return cfg, RTCProcessor(cfg, **extra)


@pytest.mark.parametrize("mode", ["guided", "trained"])
def test_pi05_real_time_chunking_composes_with_guidance(mode):
    """PI05 with LeRobot's real-time chunking: guided mode (RTCProcessor's prefix guidance
    around denoise_step) and, in LeRobot 0.7, trained mode (a hard clean prefix, timestep
    [B, H] with t = 0 on the prefix). NUDGE steers the rest of the chunk; weight 0 is
    bit-identical; a hard prefix stays exactly the previous chunk's actions."""
    from lerobot.policies.pi05.modeling_pi05 import PI05Pytorch

    cfg, proc = _rtc(mode=mode)
    model = _stand_in(PI05Pytorch, _flow_config(rtc_config=cfg, rtc_training_max_delay=3), proc)
    prev = torch.tensor(READY).repeat(2, H, 1) + 0.2
    prev = torch.cat([prev, torch.zeros(2, H, D - 7)], -1)
    policy = _flow_policy(model, prev_chunk_left_over=prev, inference_delay=2, execution_horizon=4)
    guide = _flow_guide(0.05)
    with torch.no_grad():  # LeRobot's RTC computes its prefix correction with autograd
        bare_rtc = policy.predict_action_chunk(_flow_batch())
    plain = _flow_policy(_stand_in(PI05Pytorch, _flow_config()))
    with torch.inference_mode():
        bare_plain = plain.predict_action_chunk(_flow_batch())
    assert not torch.equal(bare_rtc, bare_plain)  # real-time chunking did act
    with torch.no_grad():
        with attach(policy, nudge.Guide(guide.cost, guide.decoder, w=0.0)):
            off = policy.predict_action_chunk(_flow_batch())
        with attach(policy, guide) as att:
            on = policy.predict_action_chunk(_flow_batch())
            infos = list(att.infos)
        after = policy.predict_action_chunk(_flow_batch())
    assert torch.equal(bare_rtc, off) and torch.equal(bare_rtc, after)
    assert len(infos) == K and all(i.active for i in infos)
    assert not torch.equal(on, bare_rtc) and torch.isfinite(on).all()
    c = guide.cost
    assert float(c(on[..., :7])[0].sum()) < float(c(bare_rtc[..., :7])[0].sum())
    if mode == "trained":
        assert torch.equal(on[:, :2], prev[:, :2]) and torch.equal(bare_rtc[:, :2], prev[:, :2])


def test_smolvla_select_action_with_a_stand_in_network():
    """SmolVLA's real select_action, which calls _get_action_chunk and not
    predict_action_chunk, on the real SmolVLAPolicy and config; only its VLAFlowMatching
    backbone pass and denoise_step network are stand-ins."""
    pytest.importorskip("transformers")
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy, VLAFlowMatching

    cfg = SmolVLAConfig(
        input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
                        "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 8, 8))},
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        chunk_size=H, n_action_steps=H, num_steps=K, resize_imgs_with_padding=None, device="cpu")
    policy = object.__new__(SmolVLAPolicy)
    torch.nn.Module.__init__(policy)
    policy.config = cfg
    policy.model = _stand_in(VLAFlowMatching, cfg)
    policy.reset()
    stats = {"observation.state": {"mean": torch.tensor(READY), "std": 0.5 * torch.ones(7)}}  # SmolVLA: MEAN_STD
    norm = state_normalizer(cfg, stats)
    obs = {"observation.state": norm.normalize(torch.tensor(READY).expand(2, 7)),
           "observation.image": torch.zeros(2, 3, 8, 8),
           "observation.language.tokens": torch.zeros(2, 3, dtype=torch.long),
           "observation.language.attention_mask": torch.ones(2, 3, dtype=torch.bool)}
    robot = nudge.load_robot("panda")
    world = Box(center=(0.45, 0.0, 0.45), half_extents=(0.3, 0.3, 0.3))
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)

    def chunk(w):
        policy.reset()
        torch.manual_seed(5)  # SmolVLA draws its noise from the global generator
        if w is None:
            return torch.stack([policy.select_action(dict(obs)) for _ in range(H)], 1)
        guide = nudge.Guide(cost, JointPose(robot, action_dim=D), w=w)
        with attach(policy, guide, state_norm=norm) as att:
            out = torch.stack([policy.select_action(dict(obs)) for _ in range(H)], 1)
            assert att.chunks == 1 and len(att.infos) == K
            torch.testing.assert_close(att.q_t, torch.tensor(READY).expand(2, 7))
        return out

    with torch.inference_mode():
        bare, off, on, after = chunk(None), chunk(0.0), chunk(0.05), chunk(None)
    assert torch.equal(bare, off) and torch.equal(bare, after) and not torch.equal(bare, on)
    assert float(cost(on)[0].sum()) < float(cost(bare)[0].sum())
    assert "_get_action_chunk" not in policy.__dict__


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
