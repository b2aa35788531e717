"""Checkpoints: the round trip, the shipped checkpoints load with their parameter names, and
bad files are errors naming the file."""

import json

import pytest
import torch

from nudge.bench.kit.checkpoint import load_checkpoint, save_checkpoint
from nudge.bench.kit.denoiser import ChunkDenoiser

pytest.importorskip("safetensors")


def _net(seed=0):
    torch.manual_seed(seed)
    net = ChunkDenoiser(horizon=4, action_dim=3, cond_dim=5, hidden=16, depth=2, emb=8)
    torch.nn.init.normal_(net.out.weight)  # the init zeroes the output layer
    return net


def test_round_trip(tmp_path):
    net, stats = _net(), {"action_min": -torch.arange(3.0), "action_max": torch.arange(3.0) + 1}
    path = tmp_path / "sub" / "p.safetensors"
    save_checkpoint(path, net, stats, {"task": json.dumps({"radius": 0.25})}, {"steps_done": 7, "loss": 0.5})
    ck = load_checkpoint(path, "test-policy", "make one", required=("action_min", "task"))
    assert ck.net.config == net.config and not ck.net.training
    assert ck.net.state_dict().keys() == net.state_dict().keys()
    assert all(torch.equal(ck.net.state_dict()[k], v) for k, v in net.state_dict().items())
    assert ck.tensors.keys() == stats.keys() and all(torch.equal(ck.tensors[k], v) for k, v in stats.items())
    assert ck.metadata == {"task": '{"radius": 0.25}'} and ck.info == {"steps_done": 7, "loss": 0.5}
    x, t, c = torch.randn(2, 4, 3), torch.tensor([3, 70]), torch.randn(2, 5)
    assert torch.equal(ck.net(x, t, c), net.eval()(x, t, c))


def test_reserved_names_are_refused(tmp_path):
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(tmp_path / "p.safetensors", _net(), {"net.x": torch.zeros(1)})
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(tmp_path / "p.safetensors", _net(), {}, {"extra": "{}"})


def test_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no policy checkpoint at .*nope.safetensors; train one with `make one`"):
        load_checkpoint(tmp_path / "nope.safetensors", "test-policy", "make one")
    bad = tmp_path / "bad.safetensors"
    bad.write_text("not a checkpoint\n")
    with pytest.raises(ValueError, match=r"bad.safetensors is not a test-policy checkpoint"):
        load_checkpoint(bad, "test-policy", "make one")
    save_checkpoint(tmp_path / "p.safetensors", _net(), {"action_min": torch.zeros(3)})
    with pytest.raises(ValueError, match=r"missing \['action_max'\]"):
        load_checkpoint(tmp_path / "p.safetensors", "test-policy", "make one", required=("action_max",))


def test_the_shipped_checkpoints_load_unchanged():
    """Both tasks' committed checkpoints keep their parameter names under the kit's denoiser."""
    from safetensors import safe_open

    from nudge.bench.libero.policy import pretrained_path as libero_path
    from nudge.bench.sphere.policy import pretrained_path as sphere_path

    for path, stats in ((sphere_path(), {"action_min", "action_max"}),
                        (libero_path(), {"action_min", "action_max", "state_mean", "state_std"})):
        ck = load_checkpoint(path, "shipped", "-", required=tuple(stats))
        with safe_open(str(path), "pt") as f:
            stored = set(f.keys())
        assert stored == {f"net.{k}" for k in ck.net.state_dict()} | stats, path.name
        assert set(ck.tensors) == stats and ck.info.get("steps_done"), path.name
