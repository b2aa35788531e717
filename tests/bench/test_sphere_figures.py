"""The sphere benchmark's figures: the arm's spheres where it touches the box, every denoising
estimate in view with its clearance, and the redraw from a committed record."""

import json

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")
pytest.importorskip("matplotlib")

from nudge.bench.sphere.contact import BoxContactChecker  # noqa: E402
from nudge.bench.sphere.figures import CONTACT, contact_poses, denoising_figure, paths_figure  # noqa: E402
from nudge.bench.sphere.methods import Nudge, Vanilla  # noqa: E402
from nudge.bench.sphere.policy import load_pretrained  # noqa: E402
from nudge.bench.sphere.rollout import evaluate, rollout  # noqa: E402
from nudge.bench.sphere.task import make_episodes  # noqa: E402


@pytest.fixture(scope="module")
def demo():
    """The demo's first six episodes, unguided and with NUDGE at the benchmark's rho and kappa."""
    from nudge.bench.sphere.demo import DEMO_KAPPA, DEMO_RHO

    policy = load_pretrained()
    task, robot = policy.task, policy.robot
    checker = BoxContactChecker()
    episodes = make_episodes(robot, task, 6, seed=1, checker=checker)
    record = {"methods": {}, "n_episodes": 6, "kappa": DEMO_KAPPA, "d_safe": 0.02}
    tcp, contact, qs = {}, {}, {}
    for m in (Vanilla(policy), Nudge(policy, DEMO_RHO, DEMO_KAPPA)):
        res = rollout(m, episodes, task, robot, seed=0, progress=False)
        ev = evaluate(res, episodes, task, robot, checker)
        record["methods"][m.name] = {"summary": ev["summary"], "per_episode": ev["per_episode"]}
        tcp[m.name], contact[m.name], qs[m.name] = ev["tcp"], ev["contact"], res.q
    return policy, checker, episodes, record, tcp, contact, qs


def _pixels_of(png, color: str, tol: int = 40) -> int:
    """Pixels within ``tol`` (per channel) of ``color`` (a #rrggbb) or of its blend with white at alpha >= 0.5."""
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    c = np.array([int(color[i:i + 2], 16) for i in (1, 3, 5)])
    best = np.full(img.shape[:2], np.inf)
    for a in np.linspace(0.5, 1.0, 6):
        best = np.minimum(best, np.abs(img - (a * c + (1 - a) * 255)).max(-1))
    return int((best <= tol).sum())


def test_contact_poses_name_the_links_bullet_reports_at_contact_steps(demo):
    _, checker, episodes, record, _, contact, qs = demo
    per = record["methods"]["Vanilla"]["per_episode"]
    e = next(i for i, hit in enumerate(per["collided"]) if hit)
    poses = contact_poses(checker, qs["Vanilla"][e], contact["Vanilla"][e], episodes.box_center[e],
                          episodes.box_half[e], n=3)
    steps = torch.nonzero(contact["Vanilla"][e]).flatten().tolist()
    assert 1 <= len(poses) <= 3 and all(t in steps for t, _ in poses)
    assert poses[0][0] == steps[0] and poses[-1][0] == steps[-1]  # spread from the first contact step to the last
    assert all(links and set(links) <= set(per["touching_links"][e]) for _, links in poses)
    (t, _), = contact_poses(checker, qs["Vanilla"][e], contact["Vanilla"][e], episodes.box_center[e],
                             episodes.box_half[e], n=1)
    assert t == steps[(len(steps) - 1) // 2] or t == steps[len(steps) // 2]  # the middle contact step
    free = next(i for i, hit in enumerate(per["collided"]) if not hit)
    assert contact_poses(checker, qs["Vanilla"][free], contact["Vanilla"][free], episodes.box_center[free],
                         episodes.box_half[free]) == []


def test_paths_figure_draws_the_touching_links_spheres_in_the_contact_colour(demo, tmp_path):
    policy, checker, episodes, record, tcp, contact, qs = demo
    task = policy.task
    paths_figure(record, tcp, contact, episodes, task, tmp_path / "tcp.png", k=3)
    paths_figure(record, tcp, contact, episodes, task, tmp_path / "arm.png", k=3, q=qs,
                 robot=policy.robot.with_spheres("arm_hand"), checker=checker)
    tcp_only, with_arm = _pixels_of(tmp_path / "tcp.png", CONTACT), _pixels_of(tmp_path / "arm.png", CONTACT)
    assert tcp_only > 0  # the TCP's contact steps
    assert with_arm > 1.5 * tcp_only + 500, (tcp_only, with_arm)  # and the touching links' spheres


def test_denoising_figure_keeps_every_estimate_and_reports_the_clearances(demo, tmp_path):
    policy, _, episodes, record, _, _, qs = demo
    out = denoising_figure(policy, episodes, record, tmp_path / "d.png", rho=0.3, q_vanilla=qs["Vanilla"])
    assert (tmp_path / "d.png").stat().st_size > 10_000
    assert record["methods"]["Vanilla"]["per_episode"]["collided"][out["episode"]]
    assert len(out["unguided"]) == len(out["guided"]) == 11  # ten estimates and the final chunk
    assert out["unguided"][-1] < 0 < out["guided"][-1]  # unguided the spheres penetrate the box; guided they clear it
    assert _pixels_of(tmp_path / "d.png", "#1f77b4") > 100  # the guided clearance curve


@pytest.mark.slow  # the quick benchmark, then every method rolled out again
def test_redraw_figures_reproduces_the_record_and_refuses_one_it_does_not_match(tmp_path):
    from nudge.bench.sphere.run import redraw_figures
    from nudge.cli import main

    assert main(["bench", "sphere", "--quick", "--no-figures", "--out", str(tmp_path)]) == 0
    policy = load_pretrained()
    drawn = redraw_figures(tmp_path, policy, progress=False)
    assert len(drawn) == 3
    for name in ("sphere_paths.png", "sphere_metrics.png", "sphere_denoising.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    rec = json.loads((tmp_path / "sphere.json").read_text())
    rec["methods"]["Vanilla"]["per_episode"]["contact_steps"][drawn[0]] += 1
    (tmp_path / "sphere.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="Vanilla: episodes .* contact_steps"):
        redraw_figures(tmp_path, policy, progress=False)


def test_redraw_figures_needs_a_finished_run(tmp_path, capsys):
    from nudge.cli import main

    with pytest.raises(SystemExit):
        main(["bench", "sphere", "--redraw-figures", "--out", str(tmp_path)])
    assert f"--redraw-figures needs {tmp_path / 'sphere.json'} (a finished run)" in capsys.readouterr().err
    (tmp_path / "sphere.json").write_text("{}")
    with pytest.raises(SystemExit):
        main(["bench", "sphere", "--redraw-figures", "--quick", "--out", str(tmp_path)])
    assert "takes neither --quick nor --no-figures" in capsys.readouterr().err
