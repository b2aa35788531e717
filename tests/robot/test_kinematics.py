"""Batched FK, Jacobians and the analytic pull-back against independent references."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
import yaml

import nudge
from nudge.robot.description import parse_urdf
from tests._reference import ASSETS, ReferenceChain, ReferenceRobot, needs_reference, reference_file
from tests.conftest import central_fd, cuda, random_q

mujoco = pytest.importorskip("mujoco")

BUILTIN = nudge.builtin_robots()


def _mujoco_fk(name: str, joint_names: list[str], q: np.ndarray) -> dict[str, np.ndarray]:
    """Link poses from MuJoCo compiling built-in robot ``name``'s URDF (fixed links kept).

    ``q [B, n]`` follows ``joint_names``; locked joints take the values in the robot's
    ``robot.yml`` and mimic joints are set from their master by their URDF ``<mimic>``.
    """
    cfg = yaml.safe_load((ASSETS / name / "robot.yml").read_text())
    locked = cfg.get("locked_joints") or {}
    text = (ASSETS / name / cfg["urdf"]).read_text()
    i = text.index(">", text.index("<robot")) + 1
    text = text[:i] + '<mujoco><compiler fusestatic="false" discardvisual="false"/></mujoco>' + text[i:]
    model = mujoco.MjModel.from_xml_string(text)
    data = mujoco.MjData(model)
    mimic = {j.get("name"): (j.find("mimic").get("joint"), float(j.find("mimic").get("multiplier", 1)),
                             float(j.find("mimic").get("offset", 0)))
             for j in ET.fromstring(text).iter("joint") if j.find("mimic") is not None}
    out = []
    for qi in q:
        value = dict(zip(joint_names, qi.tolist())) | {k: float(v) for k, v in locked.items()}
        for name_, (master, mult, off) in mimic.items():
            value[name_] = mult * value[master] + off
        for j in range(model.njnt):
            data.qpos[model.jnt_qposadr[j]] = value[model.joint(j).name]
        mujoco.mj_kinematics(model, data)
        poses = {}
        for b in range(1, model.nbody):
            T = np.eye(4)
            T[:3, :3] = data.xmat[b].reshape(3, 3)
            T[:3, 3] = data.xpos[b]
            poses[model.body(b).name] = T
        out.append(poses)
    return {k: np.stack([o[k] for o in out]) for k in out[0]}


def _compare_to_mujoco(poses: dict[str, np.ndarray], name: str, joint_names, q, base_link: str, links):
    ref = _mujoco_fk(name, joint_names, q)
    base = ref[base_link] if base_link in ref else np.eye(4)
    assert set(links) - {base_link} <= set(ref), "MuJoCo dropped a link"
    for link in links:
        if link == base_link:
            continue
        T_ref = np.linalg.inv(base) @ ref[link]
        T = poses[link]
        np.testing.assert_allclose(T[:, :3, 3], T_ref[:, :3, 3], atol=1e-5, err_msg=link)
        np.testing.assert_allclose(T[:, :3, :3], T_ref[:, :3, :3], atol=1e-5, err_msg=link)


@pytest.mark.parametrize("name", BUILTIN)
def test_fk_matches_mujoco(name, gen):
    robot = nudge.load_robot(name)
    q = random_q(robot, 128, gen)
    ours = {k: v.numpy() for k, v in robot.forward_kinematics(q).items()}
    _compare_to_mujoco(ours, name, robot.joint_names, q.numpy(), robot.base_link, robot.link_names)


@pytest.mark.parametrize("name", BUILTIN)
def test_reference_chain_matches_mujoco(name, gen):
    """The tests' own torch chain (tests/_reference.py) is right: it owes nothing to nudge."""
    ref = ReferenceRobot.builtin(name)
    q = 3.0 * torch.rand(64, len(ref.joint_names), generator=gen, dtype=torch.float64) - 1.5
    poses = {k: v.numpy() for k, v in ref.forward_kinematics(q).items()}
    _compare_to_mujoco(poses, name, ref.joint_names, q.numpy(), ref.chain.root, ref.chain.link_names)


@pytest.mark.parametrize("name", BUILTIN)
def test_sphere_centers_match_the_reference_chain(name, gen):
    """Sphere centres (and their order) against the reference chain and the sphere file."""
    robot = nudge.load_robot(name)
    ref = ReferenceRobot.builtin(name)
    assert robot.joint_names == ref.joint_names and robot.base_link == ref.chain.root
    assert robot.sphere_links == ref.sphere_links
    torch.testing.assert_close(robot.sphere_radii.double(), ref.sphere_radii, rtol=0, atol=0)
    q = random_q(robot, 64, gen)
    torch.testing.assert_close(robot.sphere_centers(q), ref.sphere_centers(q), rtol=0, atol=1e-12)
    ours, theirs = robot.forward_kinematics(q), ref.forward_kinematics(q)
    for link in robot.link_names:
        torch.testing.assert_close(ours[link], theirs[link], rtol=0, atol=1e-12, msg=link)


@needs_reference("curobo_franka", "franka_panda.urdf")
def test_panda_fk_matches_reference_urdf(gen):
    """Our Panda against NVIDIA's franka_panda.urdf evaluated by pytorch_kinematics."""
    urdf = reference_file("curobo_franka", "franka_panda.urdf")
    pk = pytest.importorskip("pytorch_kinematics")
    chain = pk.build_chain_from_urdf(urdf.read_bytes()).to(dtype=torch.float64)
    robot = nudge.load_robot("panda")
    q = random_q(robot, 128, gen)
    names = chain.get_joint_parameter_names()
    q_ref = torch.stack([q[:, robot.joint_names.index(n)] if n in robot.joint_names
                         else torch.full((len(q),), 0.04, dtype=torch.float64) for n in names], dim=1)
    ref = chain.forward_kinematics(q_ref)
    ours = robot.forward_kinematics(q)
    compared = 0
    for link in robot.link_names:
        if link in ref and link != robot.base_link:
            T_ref = ref[link].get_matrix()
            torch.testing.assert_close(ours[link], T_ref, atol=1e-5, rtol=0, msg=link)
            compared += 1
    assert compared >= 10


def _rel(a, b):
    return float((a - b).norm() / b.norm().clamp(min=1e-12))


@pytest.mark.parametrize("name", BUILTIN)
def test_sphere_jacobian_and_pullback_match_finite_differences(name, gen):
    robot = nudge.load_robot(name)
    q = random_q(robot, 8, gen)
    J = robot.sphere_jacobians(q)
    assert J.shape == (8, robot.n_spheres, 3, robot.n_q)
    assert _rel(J, central_fd(robot.sphere_centers, q, batch_dims=q.ndim - 1)) < 1e-5
    g = torch.randn(8, robot.n_spheres, 3, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(robot.pullback(q, g), torch.einsum("bsc,bscq->bq", g, J))


@pytest.mark.parametrize("name", BUILTIN)
def test_ee_jacobian_matches_finite_differences(name, gen):
    robot = nudge.load_robot(name)
    q = random_q(robot, 8, gen)
    J = robot.ee_jacobian(q)
    J_lin = central_fd(lambda x: robot.ee_pose(x)[..., :3, 3], q, batch_dims=1)
    # Angular velocity: vee(dR/dq_k R^T).
    dR = central_fd(lambda x: robot.ee_pose(x)[..., :3, :3], q, batch_dims=1)  # [8, 3, 3, n_q]
    R = robot.ee_pose(q)[..., :3, :3]
    W = torch.einsum("bijk,blj->bilk", dR, R)
    J_ang = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], dim=1)
    assert _rel(J[:, :3], J_lin) < 1e-5
    assert _rel(J[:, 3:], J_ang) < 1e-5


def test_autograd_path_matches_reference_autograd(gen):
    """Autograd through ``sphere_centers`` against autograd through the reference chain.

    The package's backward is its analytic pull-back, so it is compared with plain torch
    autograd through an independent FK (no custom Function), and with gradcheck's
    finite differences.
    """
    robot = nudge.load_robot("panda")
    ref = ReferenceRobot.builtin("panda")
    q = random_q(robot, 5, gen).requires_grad_(True)
    g = torch.randn(5, robot.n_spheres, 3, generator=gen, dtype=torch.float64)
    (robot.sphere_centers(q) * g).sum().backward()
    x = q.detach().clone().requires_grad_(True)
    (ref.sphere_centers(x) * g).sum().backward()
    torch.testing.assert_close(q.grad, x.grad, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(robot.pullback(q.detach(), g), x.grad, rtol=1e-10, atol=1e-12)
    torch.autograd.gradcheck(lambda x: robot.sphere_centers(x), (q.detach()[:2].requires_grad_(True),))


_TREE_URDF = """<?xml version="1.0"?>
<robot name="tree">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
  <link name="e"/><link name="f"/><link name="tip"/>
  <joint name="j_rev" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 -0.2 0.1"/><axis xyz="1 1 0"/><limit lower="-2" upper="2"/></joint>
  <joint name="j_pris" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0 0.3 0" rpy="0 0.5 0"/><axis xyz="0 0.6 0.8"/><limit lower="-0.5" upper="0.5"/></joint>
  <joint name="j_cont" type="continuous"><parent link="b"/><child link="c"/>
    <origin xyz="0.2 0 0.1" rpy="0 0 0"/><axis xyz="0 -1 0"/></joint>
  <joint name="j_fixed" type="fixed"><parent link="c"/><child link="d"/><origin xyz="0 0 0.15" rpy="1 0 0"/></joint>
  <joint name="j_mimic" type="revolute"><parent link="d"/><child link="e"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3"/>
    <mimic joint="j_cont" multiplier="-0.5" offset="0.2"/></joint>
  <joint name="j_locked" type="revolute"><parent link="e"/><child link="f"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1"/></joint>
  <joint name="j_branch" type="revolute"><parent link="a"/><child link="tip"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1"/></joint>
</robot>
"""


@pytest.fixture
def tree_robot(tmp_path):
    path = tmp_path / "tree.urdf"
    path.write_text(_TREE_URDF)
    spheres = [nudge.CollisionSphere(link, (0.01 * i, -0.02, 0.03 * i), 0.02)
               for i, link in enumerate(["base", "a", "b", "c", "d", "e", "f", "tip"])]
    return nudge.load_robot(path, spheres=spheres, ee_link="f", locked_joints={"j_locked": 0.4}), path


def test_generic_tree_fk_matches_yourdfpy(tree_robot, gen):
    """Revolute (oblique axis), prismatic, continuous, fixed, mimic, locked and a branch."""
    yourdfpy = pytest.importorskip("yourdfpy")
    robot, path = tree_robot
    assert robot.joint_names == ["j_rev", "j_pris", "j_cont", "j_branch"]
    ref = yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=True)
    q = random_q(robot, 100, gen)
    ours = robot.forward_kinematics(q)
    for qi, k in zip(q, range(len(q))):
        cfg = dict(zip(robot.joint_names, qi.tolist()))
        cfg["j_locked"] = 0.4
        ref.update_cfg(cfg)
        for link in robot.link_names:
            np.testing.assert_allclose(ours[link][k].numpy(), ref.get_transform(link, "base"),
                                       atol=1e-9, err_msg=link)


def test_generic_tree_spheres_and_gradients_match_reference(tree_robot, gen):
    robot, path = tree_robot
    chain = ReferenceChain(path, locked={"j_locked": 0.4})
    assert robot.joint_names == chain.joint_names
    q = random_q(robot, 6, gen)

    def ref_centers(x):
        poses = chain.forward_kinematics(x)
        cs = torch.tensor([0.01, -0.02, 0.03], dtype=torch.float64)
        return torch.stack([poses[link][..., :3, :3] @ (cs * torch.tensor([i, 1.0, i], dtype=torch.float64))
                            + poses[link][..., :3, 3]
                            for i, link in enumerate(["base", "a", "b", "c", "d", "e", "f", "tip"])], dim=-2)

    torch.testing.assert_close(robot.sphere_centers(q), ref_centers(q), rtol=0, atol=1e-12)
    # Jacobians: autograd through the reference chain, per configuration.
    J_ref = torch.autograd.functional.jacobian(lambda x: ref_centers(x).sum(0), q).permute(2, 0, 1, 3)
    J = robot.sphere_jacobians(q)
    torch.testing.assert_close(J, J_ref, rtol=1e-10, atol=1e-12)
    assert _rel(J, central_fd(robot.sphere_centers, q, batch_dims=q.ndim - 1)) < 1e-5
    g = torch.randn(6, robot.n_spheres, 3, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(robot.pullback(q, g), torch.einsum("bsc,bscq->bq", g, J_ref))
    J_ee = torch.autograd.functional.jacobian(lambda x: chain.forward_kinematics(x)["f"][..., :3, 3].sum(0), q)
    torch.testing.assert_close(robot.ee_jacobian(q)[:, :3], J_ee.permute(1, 0, 2), rtol=1e-10, atol=1e-12)


def test_float32_inference_mode_and_batch_shapes(gen):
    robot = nudge.load_robot("panda")
    q64 = random_q(robot, 12, gen).reshape(3, 4, 7)
    with torch.inference_mode():
        p32 = robot.sphere_centers(q64.float())
        g = torch.ones_like(p32)
        dq = robot.pullback(q64.float(), g)
    assert p32.dtype == torch.float32 and p32.shape == (3, 4, robot.n_spheres, 3)
    assert dq.shape == (3, 4, 7)
    torch.testing.assert_close(p32.double(), robot.sphere_centers(q64), atol=1e-5, rtol=0)
    single = robot.sphere_centers(q64[0, 0])
    assert single.shape == (robot.n_spheres, 3)
    torch.testing.assert_close(single, ReferenceRobot.builtin("panda").sphere_centers(q64[0, 0]), rtol=0, atol=1e-12)
    torch.testing.assert_close(dq, robot.pullback(q64, torch.ones_like(p32).double()).float(), atol=1e-4, rtol=1e-5)


@pytest.mark.slow  # fast twin: the compiled guide of tests/test_guidance.py compiles these kernels too
def test_torch_compile_matches_eager(gen):
    robot = nudge.load_robot("panda")
    q = random_q(robot, 16, gen, dtype=torch.float32)
    kin = robot.kinematics

    def f(x):
        p, T = kin.sphere_centers_and_frames(x)
        return p, kin.pullback(T, p, torch.ones_like(p))

    p_c, g_c = torch.compile(f, fullgraph=True)(q)
    p_e, g_e = f(q)
    torch.testing.assert_close(p_c, p_e, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(g_c, g_e, atol=1e-4, rtol=1e-5)


@cuda
def test_cuda_matches_cpu(gen):
    robot = nudge.load_robot("panda")
    q = random_q(robot, 32, gen)
    p_gpu = robot.sphere_centers(q.cuda())
    g = torch.randn(32, robot.n_spheres, 3, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(p_gpu.cpu(), robot.sphere_centers(q))
    torch.testing.assert_close(robot.pullback(q.cuda(), g.cuda()).cpu(), robot.pullback(q, g))


# ------------------------------------------------------------------ bad input (SPEC 9)
def test_nonfinite_joints_raise_naming_the_tensor():
    robot = nudge.load_robot("panda")
    q = torch.zeros(4, 7)
    q[2, 3] = float("nan")
    with pytest.raises(ValueError, match=r"^q contains 1 NaN/Inf"):
        robot.sphere_centers(q)
    q[2, 3] = float("inf")
    with pytest.raises(ValueError, match="q contains"):
        robot.forward_kinematics(q)


def test_wrong_joint_count_and_dtype_raise():
    robot = nudge.load_robot("panda")
    with pytest.raises(ValueError, match=r"q must have shape \[\.\.\., 7\]"):
        robot.sphere_centers(torch.zeros(4, 6))
    with pytest.raises(ValueError, match="floating-point"):
        robot.sphere_centers(torch.zeros(4, 7, dtype=torch.long))
    with pytest.raises(ValueError, match="torch.Tensor"):
        robot.sphere_centers(np.zeros((4, 7)))


def test_joints_outside_limits_are_computed_anyway():
    """Out-of-limit joints are evaluated as given (no clamping), like the reference chain."""
    robot = nudge.load_robot("panda")
    q = robot.upper_limits + 1.0
    p = robot.sphere_centers(q)
    torch.testing.assert_close(p, ReferenceRobot.builtin("panda").sphere_centers(q.double()).to(p.dtype),
                               rtol=0, atol=1e-6)
    assert float((p - robot.sphere_centers(robot.upper_limits)).abs().max()) > 0.1  # not clamped


def test_malformed_urdfs_raise(tmp_path):
    cases = {
        "truncated": '<robot name="x"><link name="a"',
        "wrong_root": '<model name="x"><link name="a"/></model>',
        "missing_child": '<robot name="x"><link name="a"/><joint name="j" type="fixed">'
                         '<parent link="a"/><child link="zz"/></joint></robot>',
        "no_limit": '<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
                    '<parent link="a"/><child link="b"/></joint></robot>',
        "two_roots": '<robot name="x"><link name="a"/><link name="b"/></robot>',
        "bad_type": '<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="hinge">'
                    '<parent link="a"/><child link="b"/></joint></robot>',
    }
    for label, text in cases.items():
        path = tmp_path / f"{label}.urdf"
        path.write_text(text)
        with pytest.raises(ValueError, match="URDF|root"):
            parse_urdf(path)
    with pytest.raises(FileNotFoundError):
        parse_urdf(tmp_path / "absent.urdf")


def test_spheres_on_missing_link_raise(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("collision_spheres:\n  panda_link9:\n    - {center: [0, 0, 0], radius: 0.05}\n")
    with pytest.raises(ValueError, match="panda_link9"):
        nudge.load_robot("panda", spheres=bad)


def test_unknown_robot_lists_builtins():
    with pytest.raises(ValueError, match="panda"):
        nudge.load_robot("no_such_robot")
