"""The benchmark's contact checker: Bullet on the Panda's collision meshes.

Hand-made configurations (touching, 1 mm apart, penetrating) are built from Bullet's own
closest-point query, and the checker's link frames are compared with nudge's FK.
"""

import pytest
import torch

import nudge
from nudge.bench.sphere.contact import BoxContactChecker
from tests.conftest import random_q

pytest.importorskip("pybullet")

Q = torch.tensor([0.3, 0.2, -0.1, -2.1, 0.1, 2.2, 0.6], dtype=torch.float64)


@pytest.fixture(scope="module")
def checker():
    return BoxContactChecker()


def test_link_frames_match_nudge_fk(checker, gen):
    robot = nudge.load_robot("panda")
    for q in random_q(robot, 8, gen):
        checker.set_q(q)
        for link in ("panda_link3", "panda_link5", "panda_link7", "panda_hand"):
            state = checker.client.getLinkState(checker.robot, checker.link_index[link], computeForwardKinematics=True)
            T = robot.link_pose(q, link)
            torch.testing.assert_close(torch.tensor(state[4], dtype=torch.float64), T[:3, 3], atol=1e-5, rtol=0)
            R = torch.tensor(checker.client.getMatrixFromQuaternion(state[5]), dtype=torch.float64).view(3, 3)
            torch.testing.assert_close(R, T[:3, :3], atol=1e-5, rtol=0)


@pytest.mark.parametrize("gap,contact", [(1e-3, False), (0.0, True), (-2e-3, True)])
def test_touching_separated_penetrating(checker, gap, contact):
    """A box 10 cm under the hand, then moved along Bullet's own separating direction.

    For convex shapes, translating one by ``s`` along the separating normal changes the
    distance by exactly ``s``, so the moved box is ``gap`` away (touching at 0)."""
    h = torch.full((1, 3), 0.02, dtype=torch.float64)
    checker.set_q(Q)
    tcp = nudge.load_robot("panda").ee_pose(Q)[:3, 3]
    c0 = tcp + torch.tensor([0.0, 0.0, -0.12], dtype=torch.float64)
    box = checker.add_box(c0, h[0])
    pt = min(checker.client.getClosestPoints(checker.robot, box, distance=1.0), key=lambda c: c[8])
    checker.remove(box)
    d0, normal_on_b = pt[8], torch.tensor(pt[7], dtype=torch.float64)  # normal points from the box to the robot
    center = (c0 + normal_on_b * (d0 - gap))[None]
    q = Q.expand(1, 1, 7)
    d = float(checker.distance(q, center, h, max_distance=0.05))
    assert d == pytest.approx(gap, abs=1e-5 + 0.1 * abs(gap))
    hit = checker.in_contact(q, center, h)
    assert bool(hit) is contact
    links = checker.touching_links(q, center, h, hit)[0]
    nearest = checker.client.getJointInfo(checker.robot, pt[3])[12].decode()  # the link Bullet found closest
    assert (nearest in links) if contact else links == []


def test_batched_equals_one_by_one(checker, gen):
    robot = nudge.load_robot("panda")
    q = random_q(robot, 6, gen).reshape(2, 3, 7)
    c = torch.tensor([[0.45, 0.0, 0.4], [0.3, 0.2, 0.5]], dtype=torch.float64)
    h = torch.full((2, 3), 0.1, dtype=torch.float64)
    d = checker.distance(q, c, h, max_distance=1.0)
    for e in range(2):
        for t in range(3):
            assert float(d[e, t]) == float(checker.distance(q[e, t][None, None], c[e:e + 1], h[e:e + 1], 1.0))


def test_far_box_reports_the_cap_and_bad_shapes_raise(checker):
    d = checker.distance(Q.expand(1, 2, 7), torch.tensor([[5.0, 5.0, 5.0]]), torch.full((1, 3), 0.05), max_distance=0.05)
    assert (d == 0.05).all()
    with pytest.raises(ValueError, match=r"\[E, T, 7\]"):
        checker.distance(Q.expand(2, 7), torch.zeros(2, 3), torch.ones(2, 3))
