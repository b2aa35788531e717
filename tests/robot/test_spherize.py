"""Sphere fitting (nudge.robot.spherize), its CLI, and the built-in sphere sets."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from nudge.robot.spheres import CollisionSphere, load_spheres
from nudge.robot.spherize import (
    FitConfig, evaluate_spheres, fit_spheres, load_mesh, spheres_by_link, summarize_reports,
)
from nudge.cli import spherize as spherize_cli

from tests._reference import needs_reference, reference_file

REPO = Path(__file__).resolve().parents[2]
ASSETS = REPO / "src" / "nudge" / "robot" / "assets"
FAST = dict(n_surface=1200, n_candidates=800, n_volume=6000)
PANDA_SPHERE_LINKS = [f"panda_link{i}" for i in range(8)] + ["panda_hand", "panda_leftfinger", "panda_rightfinger"]


def box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.12, 0.06, 0.04))


def capsule() -> trimesh.Trimesh:
    return trimesh.creation.capsule(height=0.1, radius=0.03, count=[12, 12])


# ----------------------------------------------------------------------------- fitting

@pytest.mark.parametrize("make, min_cov, max_over", [(box, 0.88, 0.25), (capsule, 0.97, 0.25)])
def test_fit_primitive_high_coverage_low_inflation(make, min_cov, max_over):
    cfg = FitConfig(max_spheres=24, coverage=0.95, inflation=0.005, **FAST)
    fit = fit_spheres(make(), "prim", cfg)
    r = fit.report
    assert 1 <= r.n_spheres <= 24 and len(fit.spheres) == r.n_spheres
    assert r.solid == "mesh"
    assert r.coverage >= min_cov  # scored on fresh samples, so a little under the target
    assert r.over_inflation <= max_over
    # radius = depth + inflation bounds the protrusion (up to sampling of the sphere surface)
    assert r.max_protrusion <= cfg.inflation + 5e-4
    assert r.volume_coverage >= 0.95
    assert all(s.link == "prim" for s in fit.spheres)


def test_fit_capsule_needs_few_spheres():
    fit = fit_spheres(capsule(), "c", FitConfig(max_spheres=10, coverage=0.98, inflation=0.003, **FAST))
    assert fit.report.n_spheres <= 8  # a 16 cm x 6 cm capsule is a few spheres along its axis
    centers = np.array([s.center for s in fit.spheres])
    assert np.abs(centers[:, :2]).max() < 0.01  # on the axis


def test_fit_is_deterministic_for_a_seed():
    cfg = FitConfig(max_spheres=8, coverage=0.9, seed=3, **FAST)
    a = fit_spheres(box(), "b", cfg)
    b = fit_spheres(box(), "b", cfg)
    assert a.spheres == b.spheres and a.report == b.report
    c = fit_spheres(box(), "b", FitConfig(max_spheres=8, coverage=0.9, seed=4, **FAST))
    assert c.spheres != a.spheres


def test_fit_applies_transform_to_link_frame():
    T = np.eye(4)
    T[:3, 3] = (0.5, -0.2, 0.1)
    cfg = FitConfig(max_spheres=6, coverage=0.9, **FAST)
    moved = fit_spheres(capsule(), "c", cfg, transform=T)
    plain = fit_spheres(capsule(), "c", cfg)
    shift = np.array([s.center for s in moved.spheres]).mean(0) - np.array([s.center for s in plain.spheres]).mean(0)
    np.testing.assert_allclose(shift, T[:3, 3], atol=2e-3)


def test_fit_config_rejects_bad_values():
    with pytest.raises(ValueError, match="coverage"):
        FitConfig(coverage=1.5)
    with pytest.raises(ValueError, match="max_spheres"):
        FitConfig(max_spheres=0)
    with pytest.raises(ValueError, match="inflation"):
        FitConfig(inflation=-0.001)
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [2, 0, 0]], faces=[[0, 1, 2]], process=False)
    with pytest.raises(ValueError, match="positive area"):
        fit_spheres(flat, "flat", FitConfig(**FAST))


# ----------------------------------------------------------------------------- report

def test_report_single_sphere_equal_to_icosphere():
    ico = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    r = evaluate_spheres(ico, [CollisionSphere("s", (0.0, 0.0, 0.0), 0.05)], n_surface=2000, n_volume=20000)
    assert r.coverage == 1.0 and r.max_gap == 0.0
    assert r.max_protrusion < 5e-4  # only the icosphere's flat faces lie inside the sphere
    assert r.over_inflation < 0.02
    assert r.volume_coverage == 1.0
    assert r.n_spheres == 1 and r.solid == "mesh"


def test_report_shifted_sphere_matches_closed_form():
    """Sphere of radius R shifted by d from an equal icosphere: coverage, over-inflation
    and protrusion have closed forms (spherical cap, lens volume, d)."""
    R, d, tol = 0.05, 0.02, 0.002
    ico = trimesh.creation.icosphere(subdivisions=3, radius=R)
    r = evaluate_spheres(ico, (np.array([[d, 0.0, 0.0]]), np.array([R])), coverage_tol=tol,
                         n_surface=4000, n_volume=40000)
    # surface point p (|p| = R) is covered iff |p - d e| <= R + tol  <=>  p.e >= z0
    z0 = (d * d - (2 * R * tol + tol * tol)) / (2 * d)
    assert r.coverage == pytest.approx((1 - z0 / R) / 2, abs=0.02)
    lens = math.pi * (4 * R + d) * (2 * R - d) ** 2 / 12
    assert r.over_inflation == pytest.approx(1 - lens / (4 / 3 * math.pi * R ** 3), abs=0.02)
    assert r.max_protrusion == pytest.approx(d, abs=1e-3)


def test_report_empty_set_and_non_watertight_mesh():
    r = evaluate_spheres(box(), [], n_surface=500, n_volume=2000)
    assert r.n_spheres == 0 and r.coverage == 0.0 and r.over_inflation == 0.0 and r.volume_coverage == 0.0
    open_box = box()
    open_box.update_faces(np.arange(len(open_box.faces)) != 0)  # drop one triangle
    r = evaluate_spheres(open_box, [CollisionSphere("b", (0, 0, 0), 0.03)], n_surface=500, n_volume=2000)
    assert r.solid.startswith("convex hull")


def test_summarize_weights_and_counts():
    a = evaluate_spheres(box(), [CollisionSphere("b", (0, 0, 0), 0.03)], link="a", n_surface=500, n_volume=3000)
    b = evaluate_spheres(capsule(), [CollisionSphere("c", (0, 0, 0), 0.04)], link="b", n_surface=500, n_volume=3000)
    t = summarize_reports([a, b])
    assert t.n_spheres == 2 and t.link == "total"
    w = np.array([a.surface_area, b.surface_area])
    assert t.coverage == pytest.approx(np.dot([a.coverage, b.coverage], w) / w.sum())
    assert min(a.over_inflation, b.over_inflation) <= t.over_inflation <= max(a.over_inflation, b.over_inflation)


# ----------------------------------------------------------------------------- CLI

def test_cli_mesh_mode_writes_loadable_yaml(tmp_path, capsys):
    mesh = tmp_path / "part.stl"
    capsule().export(mesh)
    out = tmp_path / "s.yml"
    rc = spherize_cli.main([str(mesh), "--max-spheres", "4", "--samples", "600", "--candidates", "400",
                            "--transform", "0", "0", "0.5", "0", "0", "0", "--out", str(out)])
    assert rc == 0
    spheres = load_spheres(out)
    assert 1 <= len(spheres) <= 4 and {s.link for s in spheres} == {"part"}
    assert all(0.4 < s.center[2] < 0.6 for s in spheres)  # moved by --transform
    assert "nudge spherize" in out.read_text().splitlines()[1]
    assert "part" in capsys.readouterr().out


def test_cli_urdf_mode_resolves_paths(tmp_path):
    (tmp_path / "pkg" / "meshes").mkdir(parents=True)
    box().export(tmp_path / "pkg" / "meshes" / "b.stl")
    capsule().export(tmp_path / "c.obj")
    urdf = tmp_path / "r.urdf"
    urdf.write_text("""<robot name="r">
  <link name="a"><collision><geometry><mesh filename="package://pkg/meshes/b.stl"/></geometry></collision></link>
  <link name="b"><collision><origin xyz="0 0 0.2" rpy="0 0 0"/><geometry><mesh filename="c.obj"/></geometry></collision></link>
  <link name="c"><collision><geometry><cylinder radius="0.02" length="0.1"/></geometry></collision></link>
  <link name="d"/>
  <joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
  <joint name="j2" type="fixed"><parent link="b"/><child link="c"/></joint>
  <joint name="j3" type="fixed"><parent link="c"/><child link="d"/></joint>
</robot>""")
    meshes = spherize_cli.urdf_collision_meshes(urdf)
    assert sorted(meshes) == ["a", "b", "c"]
    assert meshes["b"].bounds[0, 2] > 0.1  # collision <origin> applied
    out = tmp_path / "s.yml"
    spherize_cli.main(["--urdf", str(urdf), "--links", "a,b", "--max-spheres", "3", "--samples", "500",
                       "--candidates", "300", "--out", str(out)])
    assert {s.link for s in load_spheres(out)} == {"a", "b"}
    with pytest.raises(ValueError, match="not in"):
        spherize_cli.urdf_collision_meshes(urdf, ["nope"])
    with pytest.raises(ValueError, match="no collision"):
        spherize_cli.urdf_collision_meshes(urdf, ["d"])
    with pytest.raises(FileNotFoundError, match="tried"):
        spherize_cli.resolve_mesh_path("package://pkg/missing.stl", tmp_path)


def test_parse_transform():
    T = spherize_cli.parse_transform([1, 2, 3, 0, 0, math.pi / 2])
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(spherize_cli.parse_transform(np.eye(4).ravel()), np.eye(4))
    with pytest.raises(ValueError, match="6 numbers"):
        spherize_cli.parse_transform([1, 2, 3])


def test_cli_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit, match="exactly one"):
        spherize_cli.main(["--out", str(tmp_path / "x.yml")])
    with pytest.raises(SystemExit, match="coverage"):
        spherize_cli.main([str(tmp_path / "none.stl"), "--coverage", "2"])


# ----------------------------------------------------------------------------- built-in sets

@pytest.mark.parametrize("robot, urdf", [("panda", "panda.urdf"), ("ur5e", "ur5e.urdf")])
def test_builtin_sets_load_on_real_links(robot, urdf):
    import yourdfpy

    spheres = load_spheres(ASSETS / robot / "spheres.yml")
    model = yourdfpy.URDF.load(str(ASSETS / robot / urdf), build_scene_graph=False, load_meshes=False)
    links = {s.link for s in spheres}
    assert links <= set(model.link_map)
    subsets = yaml.safe_load((ASSETS / robot / "subsets.yml").read_text())["subsets"]
    assert {"arm", "arm_hand", "all"} <= set(subsets)
    assert set(subsets["all"]) == links
    for name, sub in subsets.items():
        assert set(sub) <= links, name
    for f in ("README.md", "LICENSE", "sphere_fit_report.md"):
        assert (ASSETS / robot / f).is_file()


def test_panda_fingers_are_mirror_images():
    by = spheres_by_link(load_spheres(ASSETS / "panda" / "spheres.yml"))
    left = np.array([s.center for s in by["panda_leftfinger"]])
    right = np.array([s.center for s in by["panda_rightfinger"]])
    np.testing.assert_allclose(right, left * [-1, -1, 1], atol=2e-6)


def test_ur5e_joint_origins_inside_own_link_spheres():
    """Each moving link's frame origin (its joint) lies in that link's spheres: checks the
    hand-written segments are in the right frames."""
    by = spheres_by_link(load_spheres(ASSETS / "ur5e" / "spheres.yml"))
    for link in ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"):
        c = np.array([s.center for s in by[link]])
        r = np.array([s.radius for s in by[link]])
        assert (np.linalg.norm(c, axis=1) <= r).any(), link


def _pybullet_panda():
    pybullet_data = pytest.importorskip("pybullet_data")
    urdf = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    if not urdf.is_file():
        pytest.skip("pybullet's Panda URDF not found")
    return urdf


@needs_reference("curobo_franka", "franka.yml")
def test_builtin_panda_vs_curobo_on_pybullet_meshes():
    """Ours must cover at least as much as cuRobo's set (margin 0.02) with no more
    over-inflation (margin 0.02) and no more spheres, scored on the same meshes."""
    curobo = reference_file("curobo_franka", "franka.yml")
    urdf = _pybullet_panda()
    ours = spheres_by_link(load_spheres(ASSETS / "panda" / "spheres.yml"))
    ref = spheres_by_link(load_spheres(curobo))
    links = list(ours)
    meshes = spherize_cli.urdf_collision_meshes(urdf, links)
    kw = dict(n_surface=1500, n_volume=8000, n_directions=48, seed=7)
    r_ours = summarize_reports([evaluate_spheres(meshes[l], ours[l], link=l, **kw) for l in links])
    r_ref = summarize_reports([evaluate_spheres(meshes[l], ref.get(l, []), link=l, **kw) for l in links])
    assert r_ours.n_spheres <= r_ref.n_spheres
    assert r_ours.coverage >= r_ref.coverage - 0.02
    assert r_ours.over_inflation <= r_ref.over_inflation + 0.02
    assert r_ours.max_protrusion <= 0.0085  # 8 mm inflation rule


def test_fits_a_pybullet_panda_mesh():
    urdf = _pybullet_panda()
    mesh = load_mesh(urdf.parent / "meshes" / "collision" / "link6.obj")  # not watertight
    fit = fit_spheres(mesh, "panda_link6", FitConfig(max_spheres=4, coverage=0.8, inflation=0.008, **FAST))
    assert fit.report.solid.startswith("convex hull")
    assert fit.report.n_spheres == 4 and fit.report.coverage > 0.6


def test_pybullet_panda_frames_equal_builtin_frames():
    """The built-in spheres were fitted in pybullet's link frames: they must be ours."""
    import yourdfpy

    theirs = yourdfpy.URDF.load(str(_pybullet_panda()), load_meshes=False, build_collision_scene_graph=False)
    ours = yourdfpy.URDF.load(str(ASSETS / "panda" / "panda.urdf"), load_meshes=False)
    arm = [f"panda_joint{i}" for i in range(1, 8)]
    for q in np.random.default_rng(0).uniform(-1.0, 1.0, (3, 7)):
        theirs.update_cfg({**dict(zip(arm, q)), "panda_finger_joint1": 0.03, "panda_finger_joint2": 0.03})
        ours.update_cfg({**dict(zip(arm, q)), "panda_finger_joint1": 0.03})
        for link in PANDA_SPHERE_LINKS:
            np.testing.assert_allclose(ours.get_transform(link, "panda_link0"),
                                       theirs.get_transform(link, "panda_link0"), atol=1e-9)

