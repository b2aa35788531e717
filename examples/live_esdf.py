"""The live ESDF loop on one machine: a depth camera, the ESDF server, and the shipped
policy guided by the newest map -- over real ZMQ sockets on loopback.

1. A simulated depth camera (sphere tracing of a box, 640x480) sends frames stamped
   with their capture time to an ``EsdfServer`` (what ``nudge serve-esdf`` runs).
2. In the policy process an ``EsdfClient`` receives the ESDF snapshots; ``LiveWorld``
   pins one per control step and the collision cost reads clearance from it.
3. The server is stopped: the client reports the stale map and the guide falls back to
   "no guidance" (the unguided chunk, bit for bit) without blocking the loop.

    python examples/live_esdf.py
"""

from __future__ import annotations

import time

import torch

import nudge
from nudge.bench.sphere.policy import load_pretrained
from nudge.bench.sphere.task import SphereTask, make_episodes
from nudge.perception import DepthFrame, PinholeIntrinsics, look_at, render_depth
from nudge.world.service import DepthSender, EsdfClient, EsdfServer, LiveWorld


def main() -> int:
    policy = load_pretrained()                       # DDIM K = 10 over 16 joint deltas
    robot = policy.robot.with_spheres("arm_hand")
    ep = make_episodes(policy.robot, SphereTask(), 64, seed=1)
    q, goal = ep.q_start.float(), ep.p_goal.float()
    box = nudge.world.Box(center=(0.45, 0.0, 0.30), half_extents=(0.05, 0.05, 0.05))  # the real obstacle

    # Camera and server (here threads of this process; in a real setup, other processes).
    server = EsdfServer("tcp://127.0.0.1:*", "tcp://127.0.0.1:*", origin=(-0.2, -0.6, -0.1),
                        extent=(1.2, 1.2, 1.0), voxel_size=0.02).start()
    camera = DepthSender(server.frames_address)
    K = PinholeIntrinsics(fx=460.0, fy=460.0, cx=319.5, cy=239.5, width=640, height=480)
    T_cam = look_at((1.3, 0.5, 0.9), (0.45, 0.0, 0.30))
    depth = render_depth(box, K, T_cam, max_depth=3.0)
    world = LiveWorld(EsdfClient(server.snapshots_address, timeout_s=0.005, max_age_s=0.5))

    snap = world.refresh()
    for _ in range(300):  # the first map: connections take a few milliseconds to come up
        if snap.ok:
            break
        camera.send(DepthFrame(depth, K, T_cam, stamp=time.time()))
        time.sleep(0.01)
        snap = world.refresh()
    if not snap.ok:
        print(f"no map from the server: {snap.reason}")
        return 1
    print(f"ESDF snapshot #{snap.seq}: {snap.world.shape} voxels, {1e3 * snap.age_s:.1f} ms after capture")

    # The live map is just another SDF, unbiased on the faces the camera sees. This one
    # camera sees the box from the side opposite the arm, so the faces the arm approaches
    # are hidden: keep one centimetre more margin than with the exact box for them
    # (d_safe 0.03 here, 0.02 in examples/pretrained_policy.py; docs/esdf.md).
    cost = nudge.CollisionCost(robot, world, d_safe=0.03)
    decoder = policy.decoder()
    noise = torch.randn(64, 16, 7, generator=torch.Generator().manual_seed(0))
    A = policy.sample(q, goal, noise=noise)
    guide = nudge.Guide(cost, decoder, rho=0.15, kappa=nudge.calibrate_kappa(cost, decoder, A, q).kappa)
    A_g = policy.sample(q, goal, guide=guide, noise=noise)

    truth = nudge.CollisionCost(robot, box, d_safe=0.0)      # judged against the real box
    for label, chunk in (("unguided", A), ("NUDGE, live ESDF", A_g)):
        touching = int(truth.diagnostics(decoder(chunk, q)[0]).colliding.flatten(1).any(1).sum())
        print(f"{label:18s} {touching:3d} / 64 chunks touch the box")

    server.stop()                                            # the server goes away
    time.sleep(0.6)
    snap = world.refresh()
    A_f = policy.sample(q, goal, guide=guide, noise=noise)
    print(f"server stopped -> {snap.reason}")
    print(f"fallback chunk equals the unguided chunk: {torch.equal(A_f, A)}")
    camera.close()
    world.client.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
