"""What robosuite's OSC controller does with a LIBERO action, and how well our EEF-delta
decoder predicts it.

**Data.** (action, EEF motion) pairs per control step from two kinds of rollouts on the
simulator (:func:`collect_random`: smooth random actions in free space; :func:`collect_expert`:
the scripted expert of :mod:`.expert`). Each :class:`Run` holds the grip-site position
``p [T+1, 3]`` and orientation, the arm's joints ``q [T+1, 7]``, the actions ``a [T, 7]``
and a per-step contact flag (any robot geom touching a non-robot geom at the step's end:
the floor, an item, the held object). Fits use the contact-free steps only.

**Models** of the per-step displacement ``d_t = p_{t+1} - p_t`` against the normalized
position action ``a_t`` (:func:`fit_models`):

* ``gain``: ``d_t = k * a_t`` per axis (``k`` in metres per unit action);
* ``lag``: ``d_t = alpha * d_{t-1} + b * a_t`` per axis (first-order response);
* ``lag3``: ``d_t = A d_{t-1} + B a_t`` with 3x3 matrices (cross-axis coupling).

:func:`score` gives the one-step test R^2 (per axis) and residual rms on held-out runs.

**Chunks.** :func:`chunk_errors` cuts real expert rollouts into chunks of ``H`` actions and
compares, at every executed step, the simulator's grip-site position with (1) each model
applied to the actions from the chunk's start (the lag models start from the measured
displacement of the step before), (2) our :class:`~nudge.decoders.EEFDelta` decoder
(``frame="base"``, ``action_scale`` from the gain fit, IK on ``libero_robot()`` with the
grip site as tool, from the simulator's joints at the chunk start), and (3) the same decoder
fed with the lag model's displacements (:class:`LagResponse`), and the whole-body sphere
centres of the decoded joints with those of the simulator's joints.

**The decoder change a lag needs** (:class:`LagResponse`, :class:`LaggedEEFDelta`, a
prototype): the lag model maps the chunk's actions to displacements linearly,
``delta = L a + c(d_prev)`` with ``L`` block lower-triangular (``L_ij = A^(i-j) B``), so the
decoder decodes ``delta`` instead of ``scale * a`` and the pull-back is
``dC/da = L^T dC/ddelta``: a reverse recursion ``u_i = g_i + A^T u_{i+1}``,
``dC/da_i = B^T u_i`` (O(H), no matrix). It needs one more input than today's decoder:
the last step's EEF displacement (or the joint velocity) at the chunk's start.

Run everything (collection, fits, chunk errors, figure) with::

    nudge bench libero-fidelity --out data/libero_fidelity --figure docs/images/libero_fidelity.png \\
        --demos data/libero_demos
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

__all__ = ["Run", "collect_random", "collect_expert", "runs_from_demos", "fit_models", "score", "predict_positions",
           "LagResponse", "LaggedEEFDelta", "chunk_errors", "grip_robot", "FIT_MODELS"]

FIT_MODELS = ("gain", "lag", "lag3")
H = 10
WORKSPACE_LO = np.array([-0.30, -0.25, 0.12])
WORKSPACE_HI = np.array([0.10, 0.25, 0.40])


# --------------------------------------------------------------------------- data
@dataclass
class Run:
    """One rollout (module doc): ``p [T+1, 3]``, ``quat [T+1, 4]`` (xyzw), ``q [T+1, 7]``,
    ``a [T, 7]``, ``contact [T]`` (after step t), ``kind`` ("random" / "expert")."""

    p: np.ndarray
    quat: np.ndarray
    q: np.ndarray
    a: np.ndarray
    contact: np.ndarray
    kind: str
    task: int = 0
    init: int = 0
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def d(self) -> np.ndarray:
        """``[T, 3]`` per-step displacements ``p_{t+1} - p_t``."""
        return np.diff(self.p, axis=0)


def _robot_contact(task) -> bool:
    """A robot geom touches a non-robot geom at the current state (MuJoCo's contact list)."""
    d = task.data
    n = int(d.ncon)
    if n == 0:
        return False
    g = d.contact.geom[:n]
    r = task.robot_geoms
    return bool(np.any(r[g[:, 0]] ^ r[g[:, 1]]))


def _start(task, init: int) -> dict:
    from .expert import NOOP, SETTLE_STEPS, reset_episode

    obs = reset_episode(task, init)
    for _ in range(SETTLE_STEPS):
        obs, _, _, _ = task.env.step(np.asarray(NOOP))
    return obs


def _record(obs, q) -> tuple:
    return np.asarray(obs["robot0_eef_pos"], float).copy(), np.asarray(obs["robot0_eef_quat"], float).copy(), q.copy()


def collect_random(task, init: int, seed: int = 0, steps: int = 60, rho: float = 0.85, std: float = 0.6,
                   rot_std: float = 0.15) -> Run:
    """Smooth random actions (AR(1), coefficient ``rho``, stationary std ``std`` on the
    position dims, ``rot_std`` on the rotation dims, gripper open) from the settled init
    state, pulled back towards :data:`WORKSPACE_LO`/``HI`` when the hand leaves that box
    (so the hand stays in free space above the items)."""
    rng = np.random.default_rng([int(seed), int(task.index), int(init), 7])
    obs = _start(task, init)
    ps, qs, js, acts, con = [], [], [], [], []
    p, qu, j = _record(obs, task.q)
    ps.append(p), qs.append(qu), js.append(j)
    x = np.zeros(6)
    sig = np.r_[np.full(3, std), np.full(3, rot_std)]
    for _ in range(int(steps)):
        x = rho * x + np.sqrt(1 - rho ** 2) * sig * rng.standard_normal(6)
        a = np.zeros(7)
        a[:6] = x
        out = np.minimum(p - WORKSPACE_LO, 0) + np.maximum(p - WORKSPACE_HI, 0)
        a[:3] -= 20.0 * out
        a[:6] = np.clip(a[:6], -1, 1)
        a[6] = -1.0
        obs, _, _, _ = task.env.step(a)
        acts.append(a)
        con.append(_robot_contact(task))
        p, qu, j = _record(obs, task.q)
        ps.append(p), qs.append(qu), js.append(j)
    return Run(np.array(ps), np.array(qs), np.array(js), np.array(acts), np.array(con), "random", task.index, init,
               task.T_world_base.copy())


def collect_expert(task, init: int, seed: int = 0, variant: int = 0) -> Run:
    """One expert episode (:func:`.expert.run_expert`) with the per-step records above."""
    from .expert import run_expert

    rec = {"p": [], "quat": [], "q": [], "a": [], "c": []}
    first = {}

    def hook(t, step, a, obs):
        if step == 0:
            first["obs"] = True
        rec["a"].append(np.asarray(a, float).copy())
        rec["c"].append(_robot_contact(t))
        p, qu, j = _record(obs, t.q)
        rec["p"].append(p), rec["quat"].append(qu), rec["q"].append(j)

    ep = run_expert(task, init, seed=seed, variant=variant, step_hook=hook)
    o0 = {k: v[0] for k, v in ep.obs.items()}
    p0, qu0 = np.asarray(o0["robot0_eef_pos"], float), np.asarray(o0["robot0_eef_quat"], float)
    q0 = _q_from_state(task, ep.states[0])
    return Run(np.vstack([p0, rec["p"]]), np.vstack([qu0, rec["quat"]]), np.vstack([q0, rec["q"]]),
               np.array(rec["a"]), np.array(rec["c"]), "expert", task.index, init, task.T_world_base.copy())


def runs_from_demos(folder, T_world_base, skip_inits=(), max_per_task: int | None = None) -> list[Run]:
    """Expert :class:`Run` s read back from the demo files of :mod:`.demos` (grip-site
    positions ``obs/ee_pos``, joints ``obs/joint_states``, actions); a demo's last action
    has no recorded outcome and is dropped. The files carry no contact flag: every step
    counts (grasps and the carry included)."""
    import h5py

    from .demos import demo_path
    from .env import TASKS

    runs = []
    for ti in range(len(TASKS)):
        path = demo_path(folder, ti)
        if not Path(path).exists():
            continue
        with h5py.File(path, "r") as f:
            keys = sorted((k for k in f["data"] if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
            keys = [k for k in keys if int(f["data"][k].attrs["nudge_init_index"]) not in set(skip_inits)]
            for k in keys[:max_per_task]:
                g = f["data"][k]
                p, q = g["obs/ee_pos"][()], g["obs/joint_states"][()]
                a = g["actions"][()][:-1]
                runs.append(Run(p, g["obs/ee_quat"][()], q, a, np.zeros(len(a), bool), "expert", ti,
                                int(g.attrs["nudge_init_index"]), np.asarray(T_world_base, float)))
    return runs


def _q_from_state(task, state: np.ndarray) -> np.ndarray:
    from .robot import ARM_JOINTS

    qpos = state[1:1 + task.model.nq]
    return np.array([qpos[task.model.joint(j).qposadr[0]] for j in ARM_JOINTS])


# --------------------------------------------------------------------------- fits
def _pairs(runs, free_only: bool = True):
    """Stacked ``(d_prev, a, d)`` over runs; ``d_prev`` is 0 at a run's first step (the
    arm starts at rest). Steps with contact at t or t-1 dropped when ``free_only``."""
    Dp, A, D = [], [], []
    for r in runs:
        d = r.d
        dprev = np.vstack([np.zeros((1, 3)), d[:-1]])
        ok = np.ones(len(d), bool)
        if free_only:
            c = r.contact.astype(bool)
            ok = ~c & ~np.r_[False, c[:-1]]
        Dp.append(dprev[ok]), A.append(r.a[ok, :3]), D.append(d[ok])
    return np.vstack(Dp), np.vstack(A), np.vstack(D)


def fit_models(runs, free_only: bool = True) -> dict:
    """Least-squares fits of the three models (module doc) on ``runs``.

    Returns ``{"gain": {"k": [3]}, "lag": {"alpha": [3], "b": [3]}, "lag3": {"A": [3, 3],
    "B": [3, 3]}, "n": pairs}`` (lists, JSON-ready)."""
    Dp, A, D = _pairs(runs, free_only)
    k = (A * D).sum(0) / np.maximum((A * A).sum(0), 1e-12)
    alpha, b = np.zeros(3), np.zeros(3)
    for i in range(3):
        X = np.stack([Dp[:, i], A[:, i]], 1)
        alpha[i], b[i] = np.linalg.lstsq(X, D[:, i], rcond=None)[0]
    X = np.hstack([Dp, A])
    W = np.linalg.lstsq(X, D, rcond=None)[0]  # [6, 3]: d = [dp, a] W
    return {"gain": {"k": k.tolist()}, "lag": {"alpha": alpha.tolist(), "b": b.tolist()},
            "lag3": {"A": W[:3].T.tolist(), "B": W[3:].T.tolist()}, "n": int(len(D))}


def _step(model: str, fit: dict, dprev: np.ndarray, a: np.ndarray) -> np.ndarray:
    if model == "gain":
        return np.asarray(fit["gain"]["k"]) * a
    if model == "lag":
        return np.asarray(fit["lag"]["alpha"]) * dprev + np.asarray(fit["lag"]["b"]) * a
    if model == "lag3":
        return dprev @ np.asarray(fit["lag3"]["A"]).T + a @ np.asarray(fit["lag3"]["B"]).T
    raise ValueError(f"unknown model {model!r}; valid: {FIT_MODELS}")


def score(fit: dict, runs, free_only: bool = True) -> dict:
    """One-step prediction of ``d_t`` on ``runs`` (true ``d_{t-1}``): per model, R^2 per
    axis, residual rms (all axes, metres) and max |residual|."""
    Dp, A, D = _pairs(runs, free_only)
    out = {}
    for m in FIT_MODELS:
        res = D - _step(m, fit, Dp, A)
        r2 = 1 - (res ** 2).sum(0) / np.maximum(((D - D.mean(0)) ** 2).sum(0), 1e-18)
        out[m] = {"r2": r2.tolist(), "rms": float(np.sqrt((res ** 2).mean())), "max": float(np.abs(res).max()),
                  "rms_axis": np.sqrt((res ** 2).mean(0)).tolist()}
    out["n"] = int(len(D))
    return out


def predict_positions(model: str, fit: dict, p0: np.ndarray, a: np.ndarray, dprev: np.ndarray) -> np.ndarray:
    """Open-loop positions ``[H, 3]`` after each of the actions ``a [H, 3]`` from ``p0``,
    the lag models starting from the measured displacement ``dprev [3]``."""
    p, d, out = np.asarray(p0, float).copy(), np.asarray(dprev, float).copy(), []
    for t in range(len(a)):
        d = _step(model, fit, d, a[t])
        p = p + d
        out.append(p.copy())
    return np.array(out)


def fit_rotation_gain(runs, free_only: bool = True) -> np.ndarray:
    """``[3]`` per-axis gain of the per-step rotation (world-frame rotation vector of
    ``R_{t+1} R_t^T``) against the rotation action (radians per unit action)."""
    from .expert import quat_xyzw_to_matrix, rotation_log

    W, A = [], []
    for r in runs:
        R = [quat_xyzw_to_matrix(q) for q in r.quat]
        w = np.array([rotation_log(R[t + 1] @ R[t].T) for t in range(len(r.a))])
        ok = ~r.contact.astype(bool) if free_only else np.ones(len(w), bool)
        W.append(w[ok]), A.append(r.a[ok, 3:6])
    W, A = np.vstack(W), np.vstack(A)
    return (A * W).sum(0) / np.maximum((A * A).sum(0), 1e-12)


# --------------------------------------------------------------------------- the decoder prototype
class LagResponse:
    """The lag model as a linear map of a chunk (module doc): ``delta_i = A delta_{i-1} +
    B a_i`` from ``delta_0 = d_prev``. ``A``, ``B``: ``[3, 3]`` (diagonal for the per-axis
    lag). Works on torch tensors ``a [..., H, 3]``, ``d_prev [..., 3]``."""

    def __init__(self, A, B) -> None:
        self.A = torch.as_tensor(np.asarray(A, float))
        self.B = torch.as_tensor(np.asarray(B, float))

    @classmethod
    def from_fit(cls, fit: dict, model: str = "lag") -> "LagResponse":
        if model == "lag":
            return cls(np.diag(fit["lag"]["alpha"]), np.diag(fit["lag"]["b"]))
        return cls(fit["lag3"]["A"], fit["lag3"]["B"])

    def apply(self, a: torch.Tensor, d_prev: torch.Tensor) -> torch.Tensor:
        A, B = self.A.to(a), self.B.to(a)
        d, out = d_prev, []
        for i in range(a.shape[-2]):
            d = d @ A.T + a[..., i, :] @ B.T
            out.append(d)
        return torch.stack(out, dim=-2)

    def pullback(self, g: torch.Tensor) -> torch.Tensor:
        """``dC/ddelta [..., H, 3]`` -> ``dC/da = L^T dC/ddelta``: ``u_i = g_i + A^T u_{i+1}``,
        ``dC/da_i = B^T u_i``."""
        A, B = self.A.to(g), self.B.to(g)
        u = torch.zeros_like(g[..., 0, :])
        out = [None] * g.shape[-2]
        for i in range(g.shape[-2] - 1, -1, -1):
            u = g[..., i, :] + u @ A
            out[i] = u @ B
        return torch.stack(out, dim=-2)

    def matrix(self, H: int) -> torch.Tensor:
        """``L [3H, 3H]`` (block lower-triangular, ``L_ij = A^(i-j) B``), for checks."""
        L = torch.zeros(3 * H, 3 * H, dtype=self.A.dtype)
        P = [torch.eye(3, dtype=self.A.dtype)]
        for _ in range(H):
            P.append(self.A @ P[-1])
        for i in range(H):
            for j in range(i + 1):
                L[3 * i:3 * i + 3, 3 * j:3 * j + 3] = P[i - j] @ self.B
        return L


class LaggedEEFDelta:
    """A prototype decoder: the lag response in front of an :class:`~nudge.decoders.EEFDelta`
    with unit position scale (it decodes displacements in metres). ``decode(a [..., H, 7],
    q_t, d_prev)`` -> ``(q [..., H, 7], ctx)``; ``pullback(ctx, dC/dq)`` -> ``dC/da``
    (position dims through ``L^T``, rotation dims as the inner decoder's)."""

    def __init__(self, robot, response: LagResponse, rot_scale=(0.5, 0.5, 0.5), **kw) -> None:
        from nudge.decoders import EEFDelta

        self.response = response
        self.inner = EEFDelta(robot, frame="base", action_dim=7, action_scale=(1.0, 1.0, 1.0, *rot_scale), **kw)

    def decode(self, a: torch.Tensor, q_t: torch.Tensor, d_prev: torch.Tensor):
        delta = self.response.apply(a[..., :3], d_prev)
        A = torch.cat([delta, a[..., 3:]], dim=-1)
        return self.inner(A, q_t)

    def pullback(self, ctx, grad_q: torch.Tensor) -> torch.Tensor:
        g = self.inner.pullback(ctx, grad_q)
        return torch.cat([self.response.pullback(g[..., :3]), g[..., 3:]], dim=-1)


# --------------------------------------------------------------------------- chunks
def grip_robot():
    """``libero_robot()`` with robosuite's grip site as the end effector (what OSC moves)."""
    from .robot import T_HAND_GRIP, libero_robot

    return libero_robot().with_tool("panda_hand", T_HAND_GRIP)


def chunk_errors(runs, fit: dict, rot_gain, horizon: int = H, robot=None, free_only: bool = False) -> dict:
    """Predicted vs executed over chunks of ``horizon`` actions (module doc).

    Returns per predictor (``gain``, ``lag``, ``lag3``: models applied to the actions;
    ``decoder_gain``: EEFDelta with the gain scale; ``decoder_lag``: EEFDelta fed with the
    lag model's displacements) the TCP (grip-site) errors ``[n_chunks, horizon]`` (metres),
    and for the decoders the sphere-centre errors ``[n_chunks, horizon, S]``; plus
    ``chunks`` (run index, start step) and the paths for figures.
    """
    from nudge.decoders import EEFDelta

    robot = robot or grip_robot()
    k = np.asarray(fit["gain"]["k"])
    dec_gain = EEFDelta(robot, frame="base", action_dim=7, action_scale=(*k, *np.asarray(rot_gain)))
    lag = LaggedEEFDelta(robot, LagResponse.from_fit(fit, "lag"), rot_scale=tuple(np.asarray(rot_gain)))
    errs = {m: [] for m in (*FIT_MODELS, "decoder_gain", "decoder_lag")}
    sph = {"decoder_gain": [], "decoder_lag": []}
    chunks, paths = [], []
    for ri, r in enumerate(runs):
        T = len(r.a)
        d = r.d
        Twb = torch.as_tensor(r.T_world_base)
        for t0 in range(0, T - horizon + 1, horizon):
            if free_only and r.contact[t0:t0 + horizon].any():
                continue
            a = r.a[t0:t0 + horizon]
            dprev = d[t0 - 1] if t0 > 0 else np.zeros(3)
            p_sim = r.p[t0 + 1:t0 + horizon + 1]
            entry = {"run": ri, "t0": t0, "sim": p_sim, "p0": r.p[t0]}
            for m in FIT_MODELS:
                pp = predict_positions(m, fit, r.p[t0], a[:, :3], dprev)
                errs[m].append(np.linalg.norm(pp - p_sim, axis=1))
                entry[m] = pp
            q_t = torch.as_tensor(r.q[t0])
            q_sim = torch.as_tensor(r.q[t0 + 1:t0 + horizon + 1])
            c_sim = robot.sphere_centers(q_sim)
            A = torch.as_tensor(a)
            with torch.inference_mode():
                qg, _ = dec_gain(A, q_t)
                ql, _ = lag.decode(A, q_t, torch.as_tensor(dprev))
            for name, qd in (("decoder_gain", qg), ("decoder_lag", ql)):
                T_we = Twb @ robot.ee_pose(qd)
                pd = T_we[..., :3, 3].numpy()
                errs[name].append(np.linalg.norm(pd - p_sim, axis=1))
                sph[name].append(torch.linalg.norm(robot.sphere_centers(qd) - c_sim, dim=-1).numpy())
                entry[name] = pd
            chunks.append((ri, t0))
            paths.append(entry)
    return {"tcp": {m: np.array(v) for m, v in errs.items()}, "spheres": {m: np.array(v) for m, v in sph.items()},
            "chunks": chunks, "paths": paths}


def summarize(ce: dict, steps: int | None = None) -> dict:
    """Median / p95 / max of the TCP and sphere errors (mm) over the first ``steps`` steps
    of every chunk (all when None)."""
    out = {}
    for m, e in ce["tcp"].items():
        x = (e if steps is None else e[:, :steps]).ravel() * 1000
        out[m] = {"tcp_median_mm": float(np.median(x)), "tcp_p95_mm": float(np.percentile(x, 95)),
                  "tcp_max_mm": float(x.max())}
        if m in ce["spheres"]:
            s = ce["spheres"][m]
            s = (s if steps is None else s[:, :steps]).ravel() * 1000
            out[m].update(sphere_median_mm=float(np.median(s)), sphere_p95_mm=float(np.percentile(s, 95)),
                          sphere_max_mm=float(s.max()))
    out["n_chunks"] = int(len(ce["chunks"]))
    return out


# --------------------------------------------------------------------------- figure
def figure(ce: dict, path: str | Path, runs, n: int = 1) -> None:
    """Predicted (decoder with the gain scale; decoder with the lag response) vs executed
    grip-site paths of the chunks of the first ``n`` expert runs: top view and height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    shown = [e for e in ce["paths"] if e["run"] < n]
    for j, e in enumerate(shown):
        t = np.arange(e["t0"], e["t0"] + len(e["sim"])) + 1
        lab = j == 0
        for key, col, ls, name in (("sim", "k", "-", "executed (simulator)"),
                                   ("decoder_gain", "tab:red", "--", "decoded, gain-only scale"),
                                   ("decoder_lag", "tab:blue", "-", "decoded, lag response")):
            P = np.vstack([e["p0"], e[key]])
            ax[0].plot(P[:, 0], P[:, 1], ls, color=col, lw=1.6 if key == "sim" else 1.2,
                       label=name if lab else None)
            ax[1].plot(np.r_[e["t0"], t], P[:, 2], ls, color=col, lw=1.6 if key == "sim" else 1.2,
                       label=name if lab else None)
        ax[0].plot(*e["p0"][:2], "o", color="0.4", ms=3)
        ax[1].plot(e["t0"], e["p0"][2], "o", color="0.4", ms=3)
    ax[0].set_xlabel("x (m, world)")
    ax[0].set_ylabel("y (m, world)")
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[0].set_title("top view: each chunk of H = 10 actions from its start (dot)")
    ax[1].set_xlabel("control step")
    ax[1].set_ylabel("grip-site height z (m)")
    ax[1].set_title("height")
    ax[1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- the whole study
def run_study(tasks=(0, 2, 7), random_inits=(10, 11, 12), expert_inits=(10, 11), random_steps: int = 60,
              seed: int = 0, figure_path=None, out=None, log=print, demos=None, demos_per_task=None) -> dict:
    """Collect, fit on part of the runs, test on the rest, compare chunks; returns the
    numbers (and writes ``out/fidelity.json`` and the figure when given)."""
    from .env import LiberoTask

    t0 = time.perf_counter()
    rnd, exp = [], []
    for ti in tasks:
        task = LiberoTask(ti, depth_backend="raycast")
        for i in random_inits:
            rnd.append(collect_random(task, i, seed=seed, steps=random_steps))
        for i in expert_inits:
            exp.append(collect_expert(task, i, seed=seed))
        task.close()
        log(f"task {ti}: collected ({time.perf_counter() - t0:.0f} s)")
    # fit on the first random run and the first expert run of every task, test on the others
    per = len(random_inits)
    train = [r for j, r in enumerate(rnd) if j % per == 0] + [r for j, r in enumerate(exp) if j % len(expert_inits) == 0]
    test = [r for r in rnd + exp if not any(r is x for x in train)]
    fit = fit_models(train)
    rot = fit_rotation_gain(train)
    res = {"fit": fit, "rot_gain": rot.tolist(), "test": score(fit, test), "train": score(fit, train),
           "test_random": score(fit, [r for r in test if r.kind == "random"]),
           "test_expert": score(fit, [r for r in test if r.kind == "expert"]),
           "n_runs": {"train": len(train), "test": len(test)}}
    test_exp = [r for r in test if r.kind == "expert"]
    ce = chunk_errors(test_exp, fit, rot)
    res["chunks_all"] = {"all_steps": summarize(ce), "first_5": summarize(ce, 5)}
    ce_free = chunk_errors(test_exp, fit, rot, free_only=True)
    res["chunks_free"] = {"all_steps": summarize(ce_free), "first_5": summarize(ce_free, 5)}
    if demos is not None:  # every demo of the other init states: many more chunks, same expert
        T_wb = exp[0].T_world_base
        dr = runs_from_demos(demos, T_wb, skip_inits=tuple(expert_inits), max_per_task=demos_per_task)
        res["demo_runs"] = len(dr)
        res["test_demos"] = score(fit, dr, free_only=False)
        ce_d = chunk_errors(dr, fit, rot)
        res["chunks_demos"] = {"all_steps": summarize(ce_d), "first_5": summarize(ce_d, 5)}
        log(f"demo chunks: {len(ce_d['chunks'])} from {len(dr)} demos ({time.perf_counter() - t0:.0f} s)")
    res["seconds"] = time.perf_counter() - t0
    if figure_path is not None:
        figure(ce, figure_path, test_exp, n=1)
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        Path(out, "fidelity.json").write_text(json.dumps(res, indent=1))
        np.savez_compressed(Path(out, "runs.npz"), **{f"{r.kind}_{j}_{f}": getattr(r, f)
                                                       for j, r in enumerate(rnd + exp)
                                                       for f in ("p", "quat", "q", "a", "contact")})
    return res


def run(args) -> int:
    """``nudge bench libero-fidelity`` (arguments: :class:`nudge.bench.libero.cli.Fidelity`)."""
    import warnings

    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    res = run_study(tasks=tuple(int(x) for x in args.tasks.split(",")), seed=args.seed, figure_path=args.figure,
                    out=args.out, demos=args.demos, demos_per_task=args.demos_per_task)
    keys = ("fit", "rot_gain", "test", "chunks_all", "chunks_free", "chunks_demos")
    print(json.dumps({k: res[k] for k in keys if k in res}, indent=1))
    return 0
