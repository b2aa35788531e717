"""One episode of a LIBERO record re-simulated into a trace file (``nudge bench libero-trace``).

:func:`episode_trace` reads the episode's line from a run's records
(``<record>/episodes/task<k>.jsonl``: task, init state, condition, method), builds the
planner from the line's own settings (rho, kappa, d_safe, the action scale, the verifier's
margin, the seeds, ``exec_steps``, ``max_steps``) with the method registry
(:func:`.methods.make_planner`), and runs the episode again (:func:`.rollout.run_episode`),
recording (module doc of :mod:`nudge.viz.trace`, kind ``"episode"``):

* the joints and the obstacle spheres at every control step (in the robot's base frame);
* at every replan, the chunk the planner returned decoded to joints (the EEF decoder of
  the method's action scale, from the joints at that step), the unguided policy's chunk
  from the same state and noise (decoded the same way), and that replan's ESDF (one depth
  view, :meth:`~.env.LiberoTask.esdf`: the map a guided method sees) as its voxels within
  ``max_distance``.

Recording reads the simulation and renders views; it never steps it, so the episode is the
one the planner alone would run. **It can still differ from the record**: floating-point
results (MuJoCo's solver, torch's kernels) are not bit-identical across CPUs, a replan's
chunk can differ in its last bits, and after a contact, or at the step LIBERO's success
test flips, the outcome can move. The trace's ``outcome`` (in its header) holds the recorded and the
re-simulated success, steps and contact steps, and ``outcome.matches`` says whether they agree
(None for an episode cut short with ``max_steps``);
the header's ``note`` says so in words.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["find_record", "episode_trace", "OUTCOME_KEYS"]

OUTCOME_KEYS = ("success", "steps", "contact_steps", "first_contact")


def find_record(record: str | Path, task: int, init: int, condition: str, method: str) -> dict:
    """The episode line of ``method`` (its ``method_key``) in ``record``'s records; a
    ``ValueError`` naming the file and what it holds otherwise."""
    path = Path(record) / "episodes" / f"task{task}.jsonl"
    if not path.is_file():
        raise ValueError(f"--record {record}: no {path} (a nudge bench libero --out folder holds episodes/task<k>.jsonl)")
    seen = set()
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        r = json.loads(line)
        seen.add(r.get("method_key"))
        if (r.get("init"), r.get("condition"), r.get("method_key")) == (init, condition, method):
            return r
    raise ValueError(f"{path}: no episode of method {method!r}, init {init}, condition {condition!r} "
                     f"(methods there: {', '.join(sorted(map(str, seen)))})")


def _config(settings: dict):
    from .config import RunConfig

    keys = {"rho", "kappa", "d_safe", "verifier_margin", "rho_cal", "noise_seed", "max_steps", "exec_steps"}
    kw = {k: settings[k] for k in keys if settings.get(k) is not None}
    kw["action_scale"] = tuple(float(v) for v in settings["action_scale"])
    if settings.get("policy") is not None:
        raise ValueError(f"the record's policy is {settings['policy']!r}; re-simulating takes the shipped one only")
    seed = int(settings.get("episode_seed", 0))
    return RunConfig(seed=seed, **kw), seed


class _Recorder:
    """The planner, with every ``plan`` call's state, noise, chunk, unguided chunk and ESDF recorded."""

    def __init__(self, planner, policy, decoder, task) -> None:
        self.planner, self.policy, self.decoder, self.task = planner, policy, decoder, task
        self.q, self.obstacles, self.replans = [], [], []

    def __getattr__(self, name):  # name, stop, last_fallback, timing, begin, stats: the planner's
        return getattr(self.planner, name)

    def snapshot(self) -> None:
        T = np.linalg.inv(self.task.T_world_base)
        self.q.append(np.asarray(self.task.q, dtype=np.float64).copy())
        self.obstacles.append([[*(T[:3, :3] @ np.asarray(o.center) + T[:3, 3]), float(o.radius)]
                               for o in self.task.obstacles])

    def joints(self, actions) -> np.ndarray:
        import torch

        A = self.policy.normalizer.normalize(torch.as_tensor(np.asarray(actions), dtype=torch.float32))[None]
        with torch.inference_mode():
            q, _ = self.decoder(A, torch.as_tensor(self.task.q, dtype=torch.float32)[None])
        return q[0].double().numpy()

    def plan(self, state, noise):
        from .planners import finish_chunk

        if not self.q:
            self.snapshot()
        esdf = self.task.esdf()
        plain = finish_chunk(self.policy, self.policy.sample(state, noise=noise.clone()))
        chunk = self.planner.plan(state, noise)
        self.replans.append({"step": len(self.q) - 1, "plan": self.joints(chunk), "plain": self.joints(plain),
                             "esdf": esdf})
        return chunk

    def on_step(self, task, step, info) -> None:
        self.snapshot()


def episode_trace(record: str | Path, task_index: int, init: int, condition: str, method: str,
                  max_distance: float = 0.03, max_steps: int | None = None):
    """Re-simulate one recorded episode and return its trace (module doc); ``max_steps``
    cuts it short (default: the record's own budget; a cut episode's outcome is not compared)."""
    import torch

    from nudge.viz.trace import RunTrace, add_joints, esdf_voxels, robot_meta
    from nudge.world import EmptyWorld, Sphere, Union

    from .env import LiberoTask
    from .obstacles import describe
    from .methods import make_planner
    from .policy import load_pretrained
    from .rollout import run_episode

    rec = find_record(record, task_index, init, condition, method)
    settings = rec["settings"]
    cfg, seed = _config(settings)
    if max_steps is not None:
        import dataclasses

        cfg = dataclasses.replace(cfg, max_steps=int(max_steps))
    torch.set_num_threads(1)
    task, policy = LiberoTask(task_index), load_pretrained()
    try:
        planner = make_planner(method, cfg, policy, task.robot)
        decoder = policy.decoder(task.robot, action_scale=cfg.action_scale)
        recorder = _Recorder(planner, policy, decoder, task)
        again = run_episode(task, recorder, policy, init, condition, seed, cfg.noise_seed, cfg.max_steps,
                            cfg.exec_steps, on_step=recorder.on_step)
        robot, T_world_base = task.robot, np.asarray(task.T_world_base)
    finally:
        task.close()

    def world(obstacles):
        return Union([Sphere(o[:3], o[3]) for o in obstacles]) if obstacles else EmptyWorld()

    M = max((len(o) for o in recorder.obstacles), default=0)
    obstacles = np.zeros((len(recorder.q), M, 4), dtype=np.float32)  # radius 0: no obstacle in that slot
    for t, o in enumerate(recorder.obstacles):
        if o:
            obstacles[t, :len(o)] = o
    rmeta, arrays = robot_meta(robot, "arm_hand + payload")
    arrays["obstacles"] = obstacles
    steps = np.asarray([r["step"] for r in recorder.replans], dtype=np.int32)
    arrays["replan_steps"] = steps
    q = np.stack(recorder.q)
    add_joints(arrays, "q", robot, q)
    qg = {k: np.stack([r[k] for r in recorder.replans]) for k in ("plan", "plain")}
    for name, key in (("plans", "plan"), ("plans_unguided", "plain")):
        add_joints(arrays, name, robot, qg[key])
    for t in range(len(q)):  # clearance against the obstacles where the robot stands
        arrays["q__clearance"][t] = _clearance(robot, q[t], world(recorder.obstacles[t]))
    for r, s in enumerate(steps):
        for name, key in (("plans", "plan"), ("plans_unguided", "plain")):
            arrays[f"{name}__clearance"][r] = _clearance(robot, qg[key][r], world(recorder.obstacles[s]))
    vox = [esdf_voxels(r["esdf"], max_distance) for r in recorder.replans]
    arrays["esdf_voxels"] = np.concatenate([v[0] for v in vox]) if vox else np.zeros((0, 3), np.int16)
    arrays["esdf_distance"] = np.concatenate([v[1] for v in vox]) if vox else np.zeros(0, np.float16)
    arrays["esdf_offsets"] = np.cumsum([0] + [len(v[0]) for v in vox]).astype(np.int64)
    e0 = recorder.replans[0]["esdf"] if recorder.replans else None
    recorded = {k: rec[k] for k in OUTCOME_KEYS}
    resim = {"success": bool(again.success), "steps": int(again.steps), "contact_steps": int(again.contact_steps),
             "first_contact": again.first_contact}
    matches = recorded == resim if max_steps is None else None
    def said(o):
        return (f"{'success' if o['success'] else 'failure'} in {o['steps']} steps, {o['contact_steps']} contact "
                f"steps")

    note = f"re-simulated: {said(resim)}" + ("" if matches else f"; the record: {said(recorded)} (see docs/viewer.md)"
                                             if matches is False else f" (cut at {max_steps} steps)")
    meta = {"kind": "episode", **rmeta, "d_safe": float(cfg.d_safe), "world": {"primitives": []},
            "title": f"LIBERO-Object task {task_index}, init {init}, {describe(condition)}: {rec['method']}",
            "note": note, "outcome": {"recorded": recorded, "resimulated": resim, "matches": matches},
            "record": {"file": f"episodes/task{task_index}.jsonl", "settings": settings},
            "T_world_base": T_world_base.tolist(), "exec_steps": int(cfg.exec_steps),
            "esdf": ({"voxel_size": e0.voxel_size, "origin": list(e0.origin), "max_distance": float(max_distance)}
                     if e0 is not None else {})}
    return RunTrace(meta, arrays)


def _clearance(robot, q, world) -> np.ndarray:
    from nudge.viz.trace import config_geometry

    return config_geometry(robot, q, world)["clearance"]
