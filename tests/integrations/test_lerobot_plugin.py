"""The config-only route: ``lerobot-eval --policy.type=nudge ...`` (LeRobot 0.7's plugin mechanism).

Runs in the LeRobot 0.7 environment (``scripts/test_lerobot07.sh``), where the plugin
distribution ``plugins/lerobot_policy_nudge`` is installed; skipped elsewhere. A small real
DiffusionPolicy (random weights) is saved with its real processors to a local folder, and
LeRobot's own ``lerobot-eval`` runs it, as a separate process, in a small environment
plugin (``tests/integrations/lerobot_env/gym_nudge_panda``: the Panda in joint space next
to a box, reward = minus the collision cost). Nothing of LeRobot is mocked; nothing comes
from the hub (``HF_HUB_OFFLINE=1``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

lerobot = pytest.importorskip("lerobot")
if tuple(int(p) for p in lerobot.__version__.split(".")[:2]) < (0, 7):
    pytest.skip(f"the nudge policy type is for LeRobot 0.7 (its plugin and processor factories); this is "
                f"LeRobot {lerobot.__version__}: run scripts/test_lerobot07.sh", allow_module_level=True)
from lerobot.utils.import_utils import register_third_party_plugins  # noqa: E402

import nudge  # noqa: E402
from nudge.integrations.lerobot_plugin.build import ChunkLog  # noqa: E402
from nudge.integrations.lerobot_plugin.configuration_nudge import NudgeConfig, parse_schedule  # noqa: E402
from nudge.world import Box  # noqa: E402

ENV_DIR = Path(__file__).resolve().parent / "lerobot_env"
sys.path.insert(0, str(ENV_DIR))
import gym_nudge_panda  # noqa: E402

# The Panda's ready pose from its robot.yml (not tests.conftest: LeRobot's environments carry a
# site-packages package named `tests`, draccus', that shadows this folder).
READY = tuple(nudge.load_robot("panda").pose("ready").tolist())
STATS = {
    "observation.state": {"min": torch.tensor(READY) - 1.0, "max": torch.tensor(READY) + 1.0},
    "action": {"min": torch.tensor(READY) - 0.5, "max": torch.tensor(READY) + 0.5},
    "observation.environment_state": {"min": -torch.ones(3), "max": torch.ones(3)},
}
SCENE = "obstacles:\n  - {type: box, center: [0.45, 0.0, 0.45], half_extents: [0.3, 0.3, 0.3]}\n"


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A small DiffusionPolicy (DDIM, K = 10) saved as training would: weights, config and
    its pre/post-processor pipelines with the dataset statistics."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    root = tmp_path_factory.mktemp("nudge_plugin")
    torch.manual_seed(0)
    cfg = DiffusionConfig(
        input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(7,)),
                        "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(3,))},
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        down_dims=(32, 64), horizon=16, n_action_steps=8, n_obs_steps=2, noise_scheduler_type="DDIM",
        num_inference_steps=10, device="cpu", push_to_hub=False)
    policy = DiffusionPolicy(cfg).eval()
    pre, post = make_pre_post_processors(cfg, dataset_stats=STATS)
    path = root / "policy"
    for obj in (policy, pre, post):
        obj.save_pretrained(path)
    (root / "scene.yaml").write_text(SCENE)
    return root


def _lerobot_eval(args: list[str], cwd: Path) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("lerobot-eval")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "lerobot.scripts.lerobot_eval"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ENV_DIR), os.environ.get("PYTHONPATH", "")]),
           "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(cmd + ["--env.discover_packages_path=gym_nudge_panda", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _rewards(out: Path) -> list[float]:
    info = json.loads((out / "eval_info.json").read_text())
    return [r for task in info["per_task"] for r in task["metrics"]["sum_rewards"]]


def test_lerobot_eval_turns_nudge_on_by_configuration_alone(saved):
    """Three lerobot-eval runs of the same saved policy, seeds and episodes: bare
    (--policy.path), NUDGE at w = 0 from the command line (--policy.type=nudge, the plugin
    package named with --policy.discover_packages_path) and NUDGE at w = 0.05 from a YAML
    file (--config_path). Weight 0 reproduces the bare rewards exactly; guidance lowers the
    collision cost the environment measures and is active at every denoising step."""
    common = ["--env.type=nudge_panda", "--eval.n_episodes=2", "--eval.batch_size=2", "--eval.use_async_envs=false",
              "--policy.device=cpu"]
    policy, scene = saved / "policy", saved / "scene.yaml"
    (saved / "eval.yaml").write_text(
        f"env: {{type: nudge_panda}}\n"
        f"eval: {{n_episodes: 2, batch_size: 2, use_async_envs: false}}\n"
        f"policy:\n  type: nudge\n  device: cpu\n  base_path: {policy}\n  robot: panda\n  spheres: arm_hand\n"
        f"  world: {scene}\n  w: 0.05\n  schedule: all\n  log_path: {saved / 'guided' / 'chunks.jsonl'}\n"
        f"output_dir: {saved / 'guided'}\n")
    # A nudge config saved to a folder, run with --policy.path: LeRobot's "no pretrained path" warning stays away.
    _cfg(saved, w=0.05, robot="panda", spheres="arm_hand").save_pretrained(saved / "nudge_cfg")
    runs = {
        "bare": _lerobot_eval([f"--policy.path={policy}", f"--output_dir={saved / 'bare'}", *common], saved),
        "saved": _lerobot_eval([f"--policy.path={saved / 'nudge_cfg'}", f"--output_dir={saved / 'saved'}",
                                *common], saved),
        "off": _lerobot_eval(["--policy.type=nudge", "--policy.discover_packages_path=nudge.integrations.lerobot_plugin",
                              f"--policy.base_path={policy}", "--policy.robot=panda", f"--policy.world={scene}",
                              "--policy.w=0.0", f"--output_dir={saved / 'off'}", *common], saved),
        "guided": _lerobot_eval([f"--config_path={saved / 'eval.yaml'}"], saved),
    }
    logs = {name: run.communicate(timeout=600)[0] for name, run in runs.items()}
    for name, run in runs.items():
        assert run.returncode == 0, f"lerobot-eval ({name}) failed:\n{logs[name][-4000:]}"
    assert "NUDGE attached to DiffusionPolicy" in logs["guided"] and "NUDGE attached" in logs["off"]
    warning = "No pretrained path was provided, evaluated policy will be built from scratch (random weights)"
    for name in ("off", "guided"):  # LeRobot's warning, and our line that says it does not apply
        assert warning in logs[name] and "the weights of DiffusionPolicy were loaded from --policy.base_path" \
            in logs[name], logs[name][-4000:]
    assert "NUDGE attached to DiffusionPolicy" in logs["saved"] and "No pretrained path" not in logs["saved"]
    bare, off, guided, saved_cfg = (_rewards(saved / n) for n in ("bare", "off", "guided", "saved"))
    assert saved_cfg == guided  # the same configuration, from a folder
    assert off == bare  # bit-identical actions at weight 0, through LeRobot's whole pipeline
    assert sum(bare) < -1.0  # the unguided arm does touch the box
    assert sum(guided) > sum(bare) + 0.5 * abs(sum(bare))  # NUDGE removes at least half the cost
    records = [json.loads(line) for line in (saved / "guided" / "chunks.jsonl").read_text().splitlines()]
    assert len(records) == 2 and all(r["guided_steps"] == 10 and r["active_steps"] == 10 for r in records)


def test_lerobot_eval_shows_which_option_is_wrong(saved):
    """A wrong or missing option through lerobot-eval: its parser (draccus) reports only
    "Couldn't instantiate class NudgeConfig"; the plugin's own error line names the flag."""
    common = ["--env.type=nudge_panda", "--eval.n_episodes=1", "--eval.use_async_envs=false", "--policy.device=cpu",
              "--policy.type=nudge", "--policy.discover_packages_path=nudge.integrations.lerobot_plugin",
              "--policy.w=0.0"]
    policy, scene = saved / "policy", saved / "scene.yaml"
    (saved / "bad_scene.yaml").write_text("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: true}\n")
    cases = {
        "needs --policy.base_path": [f"--policy.world={scene}"],
        "--policy.world='nope.yaml' is not a file": [f"--policy.base_path={policy}", "--policy.world=nope.yaml"],
        "--policy.schedule must be 'all' or 'last:N'": [f"--policy.base_path={policy}", f"--policy.world={scene}",
                                                         "--policy.schedule=first:2"],
        "obstacles[0] (sphere): radius must be a number": [f"--policy.base_path={policy}",
                                                            f"--policy.world={saved / 'bad_scene.yaml'}"],
    }
    runs = {msg: _lerobot_eval([*common, *args, f"--output_dir={saved / 'never'}"], saved)
            for msg, args in cases.items()}
    for msg, run in runs.items():
        log = run.communicate(timeout=600)[0]
        assert run.returncode != 0 and "Couldn't instantiate class NudgeConfig" in log, log[-3000:]
        assert msg in log, log[-3000:]
    assert not (saved / "never").exists()


# ---------------------------------------------------------------- in-process pieces
def _cfg(saved, **kw) -> NudgeConfig:
    fields = {"base_path": str(saved / "policy"), "world": str(saved / "scene.yaml"), "w": 0.05, "device": "cpu"}
    return NudgeConfig(**{**fields, **kw})


def test_nudge_policy_through_lerobot_factories_is_bit_identical_at_weight_zero_and_detaches(saved):
    """make_policy / make_pre_post_processors (LeRobot's factories, as lerobot-eval calls
    them) build the nudge policy; select_action under inference_mode: weight 0 equals the
    base policy, guidance changes the actions, detach gives back the base policy bare."""
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    env_cfg = gym_nudge_panda.NudgePandaEnvConfig()
    base_cfg = _cfg(saved, w=0.0).base_config()

    def run(cfg):
        policy = make_policy(cfg=cfg, env_cfg=env_cfg)
        pre, post = make_pre_post_processors(policy_cfg=cfg, pretrained_path=cfg.pretrained_path,
                                             preprocessor_overrides={"device_processor": {"device": "cpu"}})
        obs = {"observation.state": torch.tensor(READY).expand(2, 7).clone(),
               "observation.environment_state": torch.zeros(2, 3)}
        policy.reset()
        torch.manual_seed(7)
        with torch.inference_mode():
            actions = torch.stack([post(policy.select_action(pre(dict(obs)))) for _ in range(10)], 1)
        return policy, actions

    _, bare = run(base_cfg)
    off_policy, off = run(_cfg(saved, w=0.0))
    on_policy, on = run(_cfg(saved, w=0.05, schedule="last:3"))
    assert type(off_policy).__name__ == "NudgePolicy" and off_policy.attachment.chunks == 2
    assert torch.equal(bare, off) and not torch.equal(bare, on)
    assert [i.step for i in on_policy.attachment.infos if i.active] == [3, 2, 1]
    base = on_policy.detach()
    base.reset()
    torch.manual_seed(7)
    pre, post = make_pre_post_processors(policy_cfg=base_cfg, pretrained_path=base_cfg.pretrained_path)
    obs = {"observation.state": torch.tensor(READY).expand(2, 7).clone(),
           "observation.environment_state": torch.zeros(2, 3)}
    with torch.inference_mode():
        again = torch.stack([post(base.select_action(pre(dict(obs)))) for _ in range(10)], 1)
    assert torch.equal(again, bare)


def test_live_esdf_world_without_a_server_falls_back_to_the_bare_policy(saved, tmp_path):
    """--policy.esdf: a LiveWorld over the ESDF service, refreshed once per chunk; with no
    server the map is missing, guidance is off with the reason logged, actions are bare."""
    pytest.importorskip("zmq")
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    log = tmp_path / "chunks.jsonl"
    cfg = _cfg(saved, world=None, esdf="tcp://127.0.0.1:1", esdf_timeout_s=0.0, log_path=str(log))
    env_cfg = gym_nudge_panda.NudgePandaEnvConfig()
    obs = {"observation.state": torch.tensor(READY).expand(2, 7).clone(),
           "observation.environment_state": torch.zeros(2, 3)}
    out = []
    for c in (cfg, cfg.base_config()):
        policy = make_policy(cfg=c, env_cfg=env_cfg)
        pre, post = make_pre_post_processors(policy_cfg=c, pretrained_path=c.pretrained_path)
        policy.reset()
        torch.manual_seed(3)
        with torch.inference_mode():
            out.append(post(policy.select_action(pre(dict(obs)))))
    assert torch.equal(out[0], out[1])
    record = json.loads(log.read_text().splitlines()[0])
    assert record["active_steps"] == 0 and record["inactive_reasons"] == ["empty world"]
    assert "no ESDF snapshot received" in record["map"]


@pytest.mark.parametrize("kw, match", [
    ({"base_path": None}, "needs --policy.base_path"),
    ({"world": None}, "exactly one world"),
    ({"esdf": "tcp://127.0.0.1:5556"}, "exactly one world"),
    ({"rho": 0.1}, "exactly one guidance weight"),
    ({"w": None, "rho": 0.1}, "needs the gradient scale"),
    ({"schedule": "first:2"}, "'all' or 'last:N'"),
    ({"decoder": "eef"}, "decoder must be one of"),
    ({"world": "/nonexistent/scene.yaml"}, "is not a file"),
    ({"base_path": "/nonexistent/policy"}, r"--policy.base_path='/nonexistent/policy'"),
    ({"robot": "kuka"}, r"--policy.robot='kuka' .*unknown robot 'kuka'"),
    ({"spheres": "wrist_only"}, r"--policy.robot='panda' with --policy.spheres='wrist_only'"),
    ({"robot": str(Path(nudge.__file__).parent / "robot" / "assets" / "ur5e" / "ur5e.urdf")},
     "has no collision spheres: give --policy.spheres=FILE.yml \\(fit one with: nudge spherize --urdf"),
])
def test_config_errors_say_what_to_do(saved, kw, match, caplog):
    with pytest.raises(ValueError, match=match) as exc:
        _cfg(saved, **kw)
    assert str(exc.value) in caplog.text  # logged too: lerobot-eval's parser hides the exception's message


def test_a_bad_scene_file_is_refused_at_parse_time_naming_the_flag_and_the_entry(saved, tmp_path):
    f = tmp_path / "scene.yaml"
    f.write_text("obstacles:\n"
                 "  - {type: box, name: shelf, center: [0, 0, 0], half_extents: [1, 1, 1], center: [1, 1, 1]}\n")
    with pytest.raises(ValueError, match=rf"--policy.world='{f}': {f}: obstacles\[0\]: key 'center' is given twice"):
        _cfg(saved, world=str(f))


def test_config_reads_the_base_policy_features_and_kappa_file(saved, tmp_path):
    cfg = _cfg(saved)
    assert cfg.type == "nudge" and str(cfg.pretrained_path) == str(saved / "policy")
    assert set(cfg.input_features) == {"observation.state", "observation.environment_state"}
    assert cfg.output_features["action"].shape == (7,)
    assert parse_schedule("last:2") == ("last", 2) and parse_schedule("all") == "all"
    nudge.KappaCalibration(kappa=4.0, n_chunks=8, n_nonzero=8, d_safe=0.02).save(tmp_path / "kappa.json")
    from lerobot.policies.factory import make_policy

    policy = make_policy(cfg=_cfg(saved, w=None, rho=0.2, kappa_file=str(tmp_path / "kappa.json")),
                         env_cfg=gym_nudge_panda.NudgePandaEnvConfig())
    guide = policy.attachment.guide
    assert guide.kappa == 4.0 and guide.weights == pytest.approx(nudge.rho_to_w(0.2, 4.0))


def test_the_kappa_recipe_in_the_docs_runs(saved, tmp_path, monkeypatch):
    """docs/lerobot.md's kappa.json recipe, as written, with its three "yours" lines given
    this test's policy, two scenes and a few batched observations."""
    import re

    text = (Path(__file__).resolve().parents[2] / "docs" / "lerobot.md").read_text()
    block = re.search(r"## Calibrating kappa.*?```python\n(.*?)```", text, re.S).group(1)
    yours = [line for line in block.splitlines() if re.search(r"# yours\b", line)]
    assert len(yours) == 3, yours
    (tmp_path / "s0.yaml").write_text(SCENE)
    (tmp_path / "s1.yaml").write_text("obstacles:\n  - {type: sphere, center: [0.4, 0.2, 0.5], radius: 0.2}\n")
    g = torch.Generator().manual_seed(0)
    observations = [{"observation.state": torch.tensor(READY) + 0.2 * torch.randn(4, 7, generator=g),
                     "observation.environment_state": torch.zeros(4, 3)} for _ in range(3)]
    block = block.replace(yours[0], f"base_path = {str(saved / 'policy')!r}")
    block = block.replace(yours[1], 'scenes = ["s0.yaml", "s1.yaml"]').replace(yours[2], "")
    monkeypatch.chdir(tmp_path)
    env = {"observations": observations}
    exec(compile(block, "docs/lerobot.md kappa recipe", "exec"), env)
    cal = nudge.KappaCalibration.load(tmp_path / "kappa.json")
    assert cal.n_chunks == 2 * 12 and cal.n_nonzero > 0 and cal.kappa > 0
    assert cal.meta["scenes"] == ["s0.yaml", "s1.yaml"] and cal.d_safe == 0.02
    guide = nudge.Guide(env["guide"].cost, env["guide"].decoder, rho=0.3, kappa=cal)
    assert guide.weights == pytest.approx(nudge.rho_to_w(0.3, cal.kappa))


def test_chunk_log_lines(tmp_path):
    log = ChunkLog(tmp_path / "sub" / "log.jsonl")
    log.write(1, [nudge.GuideInfo(2, 2, 0.0, False, "weight 0")])
    assert json.loads((tmp_path / "sub" / "log.jsonl").read_text()) == {
        "chunk": 1, "guided_steps": 1, "active_steps": 0, "cost_first_active": None,
        "inactive_reasons": ["weight 0"]}


def test_plugin_is_discovered_by_lerobot():
    """The installed distribution lerobot_policy_nudge registers the type for every LeRobot script."""
    import importlib.metadata

    from lerobot.configs.policies import PreTrainedConfig

    names = {d.metadata.get("Name") for d in importlib.metadata.distributions()}
    if "lerobot_policy_nudge" not in names:
        pytest.skip("plugins/lerobot_policy_nudge is not installed here (scripts/test_lerobot07.sh installs it)")
    register_third_party_plugins()
    assert "nudge" in PreTrainedConfig.get_known_choices()


def test_live_esdf_world_from_a_running_service_guides(saved, tmp_path):
    """--policy.esdf against a real ESDF server on loopback, fed by a simulated depth camera
    looking at the box: the policy's client receives the map, every step is guided."""
    pytest.importorskip("zmq")
    import time

    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from nudge.perception import DepthFrame, PinholeIntrinsics, look_at, render_depth
    from nudge.world.service import DepthSender, EsdfServer

    server = EsdfServer("tcp://127.0.0.1:*", "tcp://127.0.0.1:*", origin=(-0.2, -0.6, -0.1),
                        extent=(1.2, 1.2, 1.0), voxel_size=0.04).start()
    camera = DepthSender(server.frames_address)
    policy = None
    try:
        log = tmp_path / "chunks.jsonl"
        cfg = _cfg(saved, world=None, esdf=server.snapshots_address, esdf_timeout_s=0.05, esdf_max_age_s=5.0,
                   log_path=str(log))
        policy = make_policy(cfg=cfg, env_cfg=gym_nudge_panda.NudgePandaEnvConfig())
        pre, post = make_pre_post_processors(policy_cfg=cfg, pretrained_path=cfg.pretrained_path)
        K = PinholeIntrinsics(fx=120.0, fy=120.0, cx=79.5, cy=59.5, width=160, height=120)
        T_cam = look_at((1.6, 0.8, 1.2), (0.45, 0.0, 0.45))
        depth = render_depth(Box(**gym_nudge_panda.BOX), K, T_cam, max_depth=4.0)
        world = policy.attachment.guide.cost.world
        for _ in range(300):  # the first map: connections take a few milliseconds to come up
            camera.send(DepthFrame(depth, K, T_cam, stamp=time.time()))
            time.sleep(0.01)
            if world.refresh().ok:
                break
        assert world.current.ok, world.current.reason
        obs = {"observation.state": torch.tensor(READY).expand(2, 7).clone(),
               "observation.environment_state": torch.zeros(2, 3)}
        policy.reset()
        with torch.inference_mode():
            post(policy.select_action(pre(dict(obs))))
        record = json.loads(log.read_text().splitlines()[0])
        assert record["map"] == "ok" and record["active_steps"] == 10 and record["cost_first_active"] > 0
    finally:
        camera.close()
        if policy is not None:
            policy.attachment.guide.cost.world.client.close()
        server.stop()


def test_flow_policies_get_a_decoder_over_the_padded_chunk(saved):
    """PI0 / PI05 / SmolVLA sample chunks of max_action_dim (32) dims: the plugin's decoder
    takes that width, the action statistics on the real dims and identity on the padding."""
    import types

    from lerobot.configs.types import FeatureType, PolicyFeature

    from nudge.decoders.normalize import Normalizer
    from nudge.integrations.lerobot_plugin.build import build_guide

    flow = types.SimpleNamespace(
        model=types.SimpleNamespace(denoise_step=lambda **kw: None),
        config=types.SimpleNamespace(max_action_dim=32, output_features={
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}))
    norm = Normalizer.from_stats(STATS["action"], "min_max")
    guide = build_guide(_cfg(saved, schedule="last:2"), flow, norm)
    assert guide.decoder.action_dim == 32 and guide.schedule == ("last", 2)
    a = torch.rand(3, 32) * 2 - 1
    out = guide.decoder.normalizer.unnormalize(a)
    torch.testing.assert_close(out[:, :7], norm.unnormalize(a[:, :7]))
    assert torch.equal(out[:, 7:], a[:, 7:])
