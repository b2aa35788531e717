"""DART-style demonstration collection: seeded, recorded in the files, and the default unchanged.

Skipped where the libero extra is not installed. One task (butter, a flat item) is built
for the module (about 10-20 s); each episode runs in a few seconds.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("libero.libero")
h5py = pytest.importorskip("h5py")

from nudge.bench.libero import LiberoTask, TASKS  # noqa: E402
from nudge.bench.libero import demos as D  # noqa: E402
from nudge.bench.libero.expert import Collection, draw_params, run_expert  # noqa: E402

DART = Collection(dart=0.15, pushes=1.0, spread="wide")


@pytest.fixture(scope="module")
def butter():
    t = LiberoTask(6, depth_backend="raycast")
    D.use_task(t)
    yield t
    t.close()


def test_dart_is_seeded_and_labels_the_clean_action(butter):
    a = run_expert(butter, 20, seed=0, collection=DART)
    b = run_expert(butter, 20, seed=0, collection=DART)
    assert a.success and np.array_equal(a.actions, b.actions) and np.array_equal(a.executed, b.executed)
    assert a.pushed and a.pushed == b.pushed  # pushes=1.0: every episode is pushed once, during the carry
    # the label is the expert's, the executed action the disturbed one; rotation and gripper are not disturbed
    assert a.executed.shape == a.actions.shape
    assert np.abs(a.executed[:, :3] - a.actions[:, :3]).max() > 0.1
    assert np.array_equal(a.executed[:, 3:], a.actions[:, 3:])
    assert np.allclose(np.abs(a.executed[a.pushed, :3]).max(1), 1.0)  # the push is a full-scale delta
    c = run_expert(butter, 20, seed=1, collection=DART)
    assert not np.array_equal(a.actions[:20], c.actions[:20])  # another seed, another draw


def test_the_default_collection_is_todays_expert(butter):
    a = run_expert(butter, 21, seed=0)
    b = run_expert(butter, 21, seed=0, collection=Collection(spread="default"))
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.states, b.states)
    assert a.executed is None and a.pushed == []
    rng = np.random.default_rng([0, 6, 21, 0])
    assert a.params == draw_params(rng)  # the same draw from the same generator as before DART existed


def test_collection_is_recorded_and_a_folder_holds_one(butter, tmp_path):
    D.generate(tmp_path / "dart", tasks=[6], inits=[22], seed=0, progress=False, collection=DART)
    path = D.demo_path(tmp_path / "dart", 6)
    with h5py.File(path, "r") as f:
        data = f["data"]
        assert json.loads(data.attrs["nudge_collection"]) == DART.to_dict()
        g = data["demo_22"]
        assert json.loads(g.attrs["nudge_collection"]) == DART.to_dict()
        assert g["nudge_executed_actions"].shape == g["actions"].shape
        assert json.loads(g.attrs["nudge_pushed"])
    back = D.read_demo(path, "demo_22")
    assert "nudge_executed_actions" in back
    with pytest.raises(ValueError, match="different collection|collected with"):
        D.generate(tmp_path / "dart", tasks=[6], inits=[23], seed=0, progress=False)  # the default into a DART folder
    # the default writes none of it: the attributes and datasets of today's files
    D.generate(tmp_path / "plain", tasks=[6], inits=[22], seed=0, progress=False)
    with h5py.File(D.demo_path(tmp_path / "plain", 6), "r") as f:
        data = f["data"]
        assert "nudge_collection" not in data.attrs
        g = data["demo_22"]
        assert "nudge_executed_actions" not in g and not any(k in g.attrs for k in ("nudge_collection", "nudge_pushed"))
        assert sorted(g) == ["actions", "dones", "obs", "rewards", "robot_states", "states"]
    assert TASKS[6] in path.name


@pytest.mark.parametrize("kw, says", [({"dart": -0.1}, "dart"), ({"dart": 2.0}, "dart"), ({"pushes": 1.5}, "pushes"),
                                      ({"dart_rho": 1.0}, "dart_rho"), ({"spread": "huge"}, "spread")])
def test_bad_collections_are_one_line_errors(kw, says):
    with pytest.raises(ValueError, match=says):
        Collection(**kw)
