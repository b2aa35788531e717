"""An independent contact checker: the Panda's collision meshes against boxes, in Bullet.

Benchmarks judge contact with this checker, never with the guidance spheres (SPEC
section 7). It loads the Panda URDF and collision meshes that ship with ``pybullet``
(``pybullet_data/franka_panda``; Bullet uses each link mesh's convex hull) into a
headless Bullet instance and asks Bullet's own closest-point query for the signed
distance between every robot link and a box. The fingers are held open at
``finger_width`` each.

Install with ``pip install -e ".[benchmarks]"`` (pybullet).
"""

from __future__ import annotations

import contextlib
import os
import sys

import torch

__all__ = ["BoxContactChecker", "CONTACT_TOL"]

# Touching counts as contact: Bullet's distance of two touching convex shapes is 0 up to
# its solver's precision (~1e-6 m).
CONTACT_TOL = 1e-5

_ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


@contextlib.contextmanager
def _quiet_c_output():
    """Send what C code prints to fds 1 and 2 to /dev/null for the block.

    pybullet prints "pybullet build time: ..." to stderr when imported and "argv[0]=" to
    stdout when it connects, from C (Python's ``sys.stdout`` never sees it); the C stdio
    buffers are flushed before the fds come back, so nothing leaks out later.
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None)
    except (ImportError, OSError, TypeError):  # no C library to flush (Windows): quieten fds only
        libc = None
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(fd) for fd in (1, 2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        if libc is not None:
            libc.fflush(None)
        for fd, old in zip((1, 2), saved):
            os.dup2(old, fd)
            os.close(old)
        os.close(null)


def _pybullet():
    try:
        import pybullet
        import pybullet_data
        from pybullet_utils import bullet_client
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError('the contact checker needs pybullet: pip install -e ".[benchmarks]"') from e
    return pybullet, pybullet_data, bullet_client


class BoxContactChecker:
    """Signed distance between the Panda's collision meshes and axis-aligned boxes.

    Args:
        finger_width: opening of each finger (metres, 0 to 0.04).
    """

    def __init__(self, finger_width: float = 0.04) -> None:
        with _quiet_c_output():  # pybullet's banner at import and "argv[0]=" at connect
            p, pd, bc = _pybullet()
            self.client = bc.BulletClient(connection_mode=p.DIRECT)
        self._p = p
        path = os.path.join(pd.getDataPath(), "franka_panda", "panda.urdf")
        self.robot = self.client.loadURDF(path, useFixedBase=True, )
        names = {self.client.getJointInfo(self.robot, j)[1].decode(): j for j in range(self.client.getNumJoints(self.robot))}
        self._arm = [names[n] for n in _ARM_JOINTS]
        for n in ("panda_finger_joint1", "panda_finger_joint2"):
            self.client.resetJointState(self.robot, names[n], finger_width)
        self.link_index = {self.client.getJointInfo(self.robot, j)[12].decode(): j for j in names.values()}

    def set_q(self, q) -> None:
        """Put the arm at joints ``q [7]``."""
        for j, v in zip(self._arm, [float(x) for x in q]):
            self.client.resetJointState(self.robot, j, v)

    def add_box(self, center, half) -> int:
        """Create a box body (static, no mass); returns its id (remove with :meth:`remove`)."""
        shape = self.client.createCollisionShape(self._p.GEOM_BOX, halfExtents=[float(h) for h in half])
        return self.client.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape,
                                           basePosition=[float(c) for c in center])

    def remove(self, body: int) -> None:
        self.client.removeBody(body)

    def body_distance(self, body: int, max_distance: float) -> float:
        """Bullet's signed distance from the robot (at its current joints) to ``body``, capped at ``max_distance``."""
        pts = self.client.getClosestPoints(self.robot, body, distance=max_distance)
        return min((pt[8] for pt in pts), default=max_distance)

    def distance(self, q: torch.Tensor, center: torch.Tensor, half: torch.Tensor,
                 max_distance: float = 0.05) -> torch.Tensor:
        """Signed robot-to-box distance ``[E, T]`` for joints ``q [E, T, 7]`` and one box per episode.

        Args:
            q: joints of ``E`` episodes over ``T`` steps.
            center, half: ``[E, 3]`` box centre and half sides (axis-aligned).
            max_distance: distances above it are reported as ``max_distance``.

        Returns:
            float64 ``[E, T]``: negative = penetration depth, 0 = touching.
        """
        q = torch.as_tensor(q, dtype=torch.float64).cpu()
        if q.ndim != 3 or q.shape[-1] != 7:
            raise ValueError(f"q must be [E, T, 7], got {tuple(q.shape)}")
        E, T = q.shape[:2]
        out = torch.empty(E, T, dtype=torch.float64)
        for e in range(E):
            box = self.add_box(center[e], half[e])
            try:
                for t in range(T):
                    self.set_q(q[e, t])
                    out[e, t] = self.body_distance(box, max_distance)
            finally:
                self.remove(box)
        return out

    def touching_links(self, q: torch.Tensor, center: torch.Tensor, half: torch.Tensor,
                       contact: torch.Tensor) -> list[list[str]]:
        """For each episode, the robot links that touch its box at the steps where ``contact [E, T]`` is True."""
        names = {v: k for k, v in self.link_index.items()}
        out = []
        for e in range(q.shape[0]):
            links: set[str] = set()
            steps = torch.nonzero(contact[e]).flatten().tolist()
            if steps:
                box = self.add_box(center[e], half[e])
                try:
                    for t in steps:
                        self.set_q(q[e, t])
                        links |= {names[pt[3]] for pt in self.client.getClosestPoints(self.robot, box, distance=CONTACT_TOL)
                                  if pt[8] <= CONTACT_TOL}
                finally:
                    self.remove(box)
            out.append(sorted(links))
        return out

    def in_contact(self, q: torch.Tensor, center: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
        """Contact ``[E, T]`` bool: signed distance ``<= CONTACT_TOL`` (touching counts); arguments as :meth:`distance`."""
        return self.distance(q, center, half, max_distance=1e-3) <= CONTACT_TOL
