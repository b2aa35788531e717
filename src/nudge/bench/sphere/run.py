"""``nudge bench sphere``: every method on the same 200 episodes, the paper's table, figures.

One command reproduces the committed results (fixed seeds; the contact checker and the
rollouts are deterministic on a CPU)::

    nudge bench sphere --out benchmarks/results

writes ``sphere.md`` (our table beside the paper's), ``sphere.json`` (every number,
per-episode records, seeds, kappa, machine), ``sphere_paths.png`` (TCP paths of a few
episodes per method, the arm's spheres at a contact step), ``sphere_metrics.png`` (the
metrics as bars) and ``sphere_denoising.png`` (one chunk's clean estimates across the 10
denoising steps, unguided beside guided, and their sphere clearances) and
``sphere_rho_sweep.png`` (NUDGE over a wider range of rho against the baselines).
``--quick`` runs 8 episodes, no sweep: a smoke test for CI, not a result.
``--redraw-figures`` redraws the figures of a finished run from its ``sphere.json``
(:func:`redraw_figures`).

Seeds: test episodes ``seed`` (default 1), calibration episodes ``calib_seed`` (2,
disjoint from the test set), sampler noise ``noise_seed`` (0, identical for every
method). ``kappa`` is the median non-zero l_inf guidance-gradient norm over every chunk
the unguided policy plans on the calibration episodes (SPEC section 3). Besides the
paper's three rho, the table has one NUDGE row whose rho is chosen on the calibration
episodes alone (highest success over ``SWEEP``), the way a user would tune it; one row
with the Gauss-Newton step (:class:`nudge.GaussNewtonStep`, its gain and iterations
chosen on the calibration episodes alone over ``GN_CANDIDATES``, rho ``GN_RHO`` as its
cap), and that step with the verifier (:class:`nudge.NudgeVerifier`).

The robot executes every method's chunks under the Panda's joint velocity limits at the
task's control period (:meth:`~nudge.bench.sphere.task.SphereTask.max_joint_step`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import torch

import nudge

from ..kit.commands import command_line
from ..kit.report import machine_info, markdown_table
from .box_per_row import BoxPerRow
from .cli import Bench
from .contact import BoxContactChecker
from .methods import Nudge, NudgeVerified, OmniGuideStyle, PostProjected, RailStyle, Vanilla
from .policy import SpherePolicy, load_pretrained
from .rollout import METRICS, Rollout, rollout, evaluate
from .task import Episodes, make_episodes

__all__ = ["PAPER", "calibrate", "redraw_figures", "run_benchmark", "run", "table_methods", "write_figures"]

# The paper's Table "Sphere-manifold results" (SPEC section 7).
PAPER = {
    "Vanilla": (37.0, 82.0, 54.0, 16.4, 84.3, 2.78),
    "Post-Projection": (25.0, 29.0, 14.5, 4.7, 56.4, 4.84),
    "OmniGuide-style": (39.0, 81.0, 52.0, 15.98, 84.9, 2.71),
    "RAIL-style": (37.5, 37.5, 0.0, 0.0, 82.9, 2.73),
    "NUDGE rho=0.01": (42.0, 73.0, 47.0, 13.8, 80.5, 3.00),
    "NUDGE rho=0.04": (66.5, 73.0, 10.0, 0.91, 83.6, 2.86),
    "NUDGE rho=0.07": (71.5, 73.5, 2.5, 0.21, 83.0, 2.87),
}
_COLS = [("Method", "method"), ("Success %", "success"), ("Reach %", "reach"), ("Coll. Ep. %", "coll_ep"),
         ("Coll. Rate %", "coll_rate"), ("On-Sphere %", "on_sphere"), ("Sphere Err. (cm)", "sphere_err_cm")]


def calibrate(policy: SpherePolicy, episodes: Episodes, noise_seed: int = 0, d_safe: float = 0.02,
              progress: bool = False) -> nudge.KappaCalibration:
    """kappa from every chunk the unguided policy plans along its rollouts of ``episodes``."""
    task, robot = policy.task, policy.robot
    res = rollout(Vanilla(policy), episodes, task, robot, seed=noise_seed, progress=progress)
    R, E = res.chunks.shape[:2]
    A = policy.normalizer.normalize(res.chunks).reshape(R * E, task.horizon, robot.n_q)
    q_t = res.q[:, ::task.exec_steps][:, :R].transpose(0, 1).reshape(R * E, robot.n_q)
    world = BoxPerRow(episodes.box_center.repeat(R, 1), episodes.box_half.repeat(R, 1))
    cost = nudge.CollisionCost(robot.with_spheres("arm_hand"), world, d_safe=d_safe)
    meta = {"episodes": E, "chunks": R * E, "seed": episodes.seed, "noise_seed": noise_seed, "d_safe": d_safe}
    return nudge.calibrate_kappa(cost, policy.decoder(), A, q_t, meta=meta)


def select_rho(policy: SpherePolicy, calib: Episodes, kappa: float, candidates, noise_seed: int, d_safe: float,
               checker, progress: bool = False) -> tuple[float, dict]:
    """The rho with the highest success on the calibration episodes (ties: fewer collision episodes, then smaller rho).

    Never looks at the test episodes; returns ``(rho, {rho: success %})``.
    """
    task, robot = policy.task, policy.robot
    scores = {}
    for rho in candidates:
        res = rollout(Nudge(policy, rho, kappa, d_safe=d_safe), calib, task, robot, seed=noise_seed, progress=False)
        s = evaluate(res, calib, task, robot, checker)["summary"]
        scores[rho] = (s["success"], -s["coll_ep"], -rho)
    best = max(scores, key=scores.get)
    if progress:
        print(f"  rho chosen on the calibration episodes: {best:g} "
              f"(success {scores[best][0]:.1f}%)", file=sys.stderr)
    return best, {str(k): v[0] for k, v in scores.items()}


# The Gauss-Newton step's candidates (gain, iterations on the last step) and its rho (the cap w_k).
GN_CANDIDATES = ((1.0, 1), (1.0, 2), (2.0, 1), (2.0, 2), (3.0, 1))
GN_RHO = 0.5


def select_gauss_newton(policy: SpherePolicy, calib: Episodes, kappa: float, noise_seed: int, d_safe: float,
                        checker, candidates=GN_CANDIDATES, rho: float = GN_RHO,
                        progress: bool = False) -> tuple[nudge.GaussNewtonStep, dict]:
    """The Gauss-Newton step with the highest success on the calibration episodes.

    Ties: fewer collision episodes, then the smaller sphere error, then fewer iterations
    and the smaller gain. Never looks at the test episodes; returns the step and every
    candidate's calibration summary.
    """
    task, robot = policy.task, policy.robot
    scores, summaries = {}, {}
    for gain, iters in candidates:
        step = nudge.GaussNewtonStep(gain=gain, iters=iters)
        res = rollout(Nudge(policy, rho, kappa, d_safe=d_safe, step_rule=step), calib, task, robot, seed=noise_seed,
                      progress=False)
        s = evaluate(res, calib, task, robot, checker)["summary"]
        scores[(gain, iters)] = (s["success"], -s["coll_ep"], -round(s["sphere_err_cm"], 3), -iters, -gain)
        summaries[f"gain={gain:g}, iters={iters}"] = s
    gain, iters = max(scores, key=scores.get)
    if progress:
        print(f"  Gauss-Newton step chosen on the calibration episodes: gain {gain:g}, {iters} "
              f"iteration{'' if iters == 1 else 's'}", file=sys.stderr)
    return nudge.GaussNewtonStep(gain=gain, iters=iters), summaries


def methods(policy: SpherePolicy, kappa: float, rhos=(0.01, 0.04, 0.07), d_safe: float = 0.02) -> list:
    return [Vanilla(policy), PostProjected(policy, d_safe=d_safe), OmniGuideStyle(policy), RailStyle(policy),
            RailStyle(policy, relative=True)] + \
        [Nudge(policy, rho, kappa, d_safe=d_safe) for rho in rhos]


def table_methods(policy: SpherePolicy, kappa: float, chosen: float, gn: nudge.GaussNewtonStep,
                  rhos=(0.01, 0.04, 0.07), d_safe: float = 0.02) -> list:
    """The table's rows in order: :func:`methods`, NUDGE at the ``chosen`` rho, the Gauss-Newton
    step ``gn`` (rho :data:`GN_RHO` its cap) and that step with the verifier."""
    ms = methods(policy, kappa, rhos, d_safe)
    ms.append(Nudge(policy, chosen, kappa, d_safe=d_safe))
    ms[-1].name = f"NUDGE rho={chosen:g} (chosen on calibration)"
    ms.append(Nudge(policy, GN_RHO, kappa, d_safe=d_safe, step_rule=gn))
    ms.append(NudgeVerified(policy, GN_RHO, kappa, d_safe=d_safe, step_rule=gn))
    return ms


SWEEP = (0.005, 0.01, 0.02, 0.04, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5)
GN_SWEEP = (0.01, 0.04, 0.1, 0.2, 0.5)  # the Gauss-Newton step (with and without the verifier) over its cap rho


def run_benchmark(policy: SpherePolicy, n_episodes: int = 200, n_calib: int = 200, seed: int = 1,
                  calib_seed: int = 2, noise_seed: int = 0, rhos=(0.01, 0.04, 0.07), d_safe: float = 0.02,
                  sweep=SWEEP, gn_sweep=GN_SWEEP, progress: bool = True) -> dict:
    """Run every method; returns the record that :func:`write` saves."""
    task, robot = policy.task, policy.robot
    checker = BoxContactChecker()
    episodes = make_episodes(robot, task, n_episodes, seed, checker=checker)
    calib = make_episodes(robot, task, n_calib, calib_seed, checker=checker)
    cal = calibrate(policy, calib, noise_seed, d_safe)
    chosen, selection = select_rho(policy, calib, cal.kappa, SWEEP, noise_seed, d_safe, checker, progress)
    gn, gn_selection = select_gauss_newton(policy, calib, cal.kappa, noise_seed, d_safe, checker, progress=progress)
    record = {"task": {k: v for k, v in asdict(task).items() if k != "ik"},
              "seeds": {"episodes": seed, "calibration": calib_seed, "noise": noise_seed},
              "n_episodes": n_episodes, "n_calibration": n_calib, "kappa": cal.kappa, "kappa_meta": cal.meta,
              "d_safe": d_safe, "policy": getattr(policy, "info", {}), "methods": {}, "timing_s": {},
              "rho_selection": {"chosen": chosen, "on": f"{n_calib} calibration episodes (seed {calib_seed})",
                                "success_by_rho": selection},
              "gauss_newton_selection": {"chosen": {"gain": gn.gain, "iters": gn.iters, "rho": GN_RHO},
                                         "on": f"{n_calib} calibration episodes (seed {calib_seed})",
                                         "candidates": gn_selection},
              "velocity_limit": {"control_period_s": task.control_period,
                                 "max_joint_step_rad": [round(v, 4) for v in task.max_joint_step(robot).tolist()]}}
    record["_tcp"], record["_contact"], record["_q"] = {}, {}, {}
    for m in table_methods(policy, cal.kappa, chosen, gn, rhos, d_safe):
        t0 = time.perf_counter()
        res = rollout(m, episodes, task, robot, seed=noise_seed, progress=progress)
        ev = evaluate(res, episodes, task, robot, checker)
        record["timing_s"][m.name] = round(time.perf_counter() - t0, 2)
        extra = {"w": m.guide.weights} if isinstance(m, Nudge) else {}
        extra["velocity_limited_steps_pct"] = res.limited_pct()
        extra.update(res.stats)
        record["methods"][m.name] = {"summary": ev["summary"], "per_episode": ev["per_episode"], **extra}
        record["_tcp"][m.name], record["_contact"][m.name], record["_q"][m.name] = ev["tcp"], ev["contact"], res.q
        if progress:
            s = ev["summary"]
            print(f"  {m.name:18s} success {s['success']:5.1f}%  reach {s['reach']:5.1f}%  coll.ep {s['coll_ep']:5.1f}%  "
                  f"sphere err {s['sphere_err_cm']:.2f} cm  ({record['timing_s'][m.name]:.1f} s)", file=sys.stderr)
    record["sweep"], record["sweep_gauss_newton"], record["sweep_gauss_newton_verifier"] = {}, {}, {}
    for rho in sweep:  # NUDGE alone over a wider range of rho (the figure sphere_rho_sweep.png)
        res = rollout(Nudge(policy, rho, cal.kappa, d_safe=d_safe), episodes, task, robot, seed=noise_seed, progress=progress)
        record["sweep"][str(rho)] = evaluate(res, episodes, task, robot, checker)["summary"]
    for rho in (gn_sweep if sweep else ()):  # the chosen Gauss-Newton step over its cap, alone and verified
        for key, cls in (("sweep_gauss_newton", Nudge), ("sweep_gauss_newton_verifier", NudgeVerified)):
            res = rollout(cls(policy, rho, cal.kappa, d_safe=d_safe, step_rule=gn), episodes, task, robot, seed=noise_seed,
                          progress=progress)
            record[key][str(rho)] = evaluate(res, episodes, task, robot, checker)["summary"]
    record["_episodes"] = episodes
    return record


def table(record: dict) -> str:
    rows = [{"method": name, **{k: round(v, 2) for k, v in m["summary"].items()}} for name, m in record["methods"].items()]
    return markdown_table(rows, _COLS, floats="{:.2f}")


def paper_table() -> str:
    """The paper's rows under its own names (its OmniGuide and RAIL are the original methods)."""
    rows = [{"method": k.replace("-style", ""), **dict(zip(METRICS, v))} for k, v in PAPER.items()]
    return markdown_table(rows, _COLS, floats="{:.2f}")


def write(record: dict, out: Path, command: str, policy: SpherePolicy, figures: bool = True) -> None:
    """``sphere.json``, ``sphere.md`` and the figures into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    tcp, contact, qs, episodes = (record.pop(k) for k in ("_tcp", "_contact", "_q", "_episodes"))
    record["command"], record["machine"] = command, machine_info()
    (out / "sphere.json").write_text(json.dumps(record, indent=1) + "\n")
    m, vl, gn = record["machine"], record["velocity_limit"], record["gauss_newton_selection"]["chosen"]
    md = (f"# Sphere-manifold benchmark\n\nCommand: `{command}`  \n"
          f"Machine: {m['cpu']} ({m['logical_cores']} logical cores), {m['os']}, Python {m['python']}, "
          f"torch {m['torch']}, {m['date']}  \n"
          f"{record['n_episodes']} test episodes (seed {record['seeds']['episodes']}), kappa = {record['kappa']:.4g} "
          f"from {record['n_calibration']} calibration episodes (seed {record['seeds']['calibration']}), "
          f"d_safe = {record['d_safe']} m.  \n"
          f"Joint velocity limits (the Panda's, from its URDF) at a {vl['control_period_s']} s control period: "
          f"at most {', '.join(f'{v:g}' for v in vl['max_joint_step_rad'])} rad per control step; "
          f"commanded steps the limit clipped: "
          + ", ".join(f"{k} {v['velocity_limited_steps_pct']:.2f}%" for k, v in record["methods"].items()) + ".  \n"
          f"Chosen on the calibration episodes only: rho = {record['rho_selection']['chosen']:g} for the paper's step; "
          f"the Gauss-Newton step's gain {gn['gain']:g} and {gn['iters']} iteration(s) on the last step, "
          f"rho = {gn['rho']:g} as its cap.\n\n"
          f"{table(record)}\n\n"
          f"The paper's table (its policy, its task details):\n\n{paper_table()}\n\n"
          f"Wall time per method (rollout + contact check): "
          + ", ".join(f"{k} {v:.1f} s" for k, v in record["timing_s"].items())
          + (f"; the whole command {record['total_time_s']:.0f} s (one thread)" if "total_time_s" in record else "")
          + "\n")
    (out / "sphere.md").write_text(md)
    if figures:
        write_figures(record, tcp, contact, qs, episodes, policy, out, BoxContactChecker())
    print(f"wrote {out}/sphere.json, sphere.md and figures", file=sys.stderr)


def write_figures(record: dict, tcp: dict, contact: dict, qs: dict, episodes: Episodes, policy: SpherePolicy,
                  out: Path, checker) -> None:
    """The four figures into ``out`` from the record and, per method, the TCP paths ``[E, T, 3]``,
    the contact ``[E, T]`` and the joints ``[E, T + 1, 7]`` (rows the figures do not draw may be zeros)."""
    from .figures import denoising_figure, metrics_figure, paths_figure, sweep_figure

    paths_figure(record, tcp, contact, episodes, policy.task, out / "sphere_paths.png", q=qs,
                 robot=policy.robot.with_spheres("arm_hand"), checker=checker)
    metrics_figure(record, PAPER, out / "sphere_metrics.png")
    if record["sweep"]:
        sweep_figure(record, out / "sphere_rho_sweep.png")
    denoising_figure(policy, episodes, record, out / "sphere_denoising.png", rho=record["rho_selection"]["chosen"],
                     q_vanilla=qs["Vanilla"])


def redraw_figures(out: Path, policy: SpherePolicy, progress: bool = True) -> list[int]:
    """The figures of a finished run, from ``<out>/sphere.json``, without rerunning the benchmark.

    Rolls every table method out again on the record's test episodes (its seeds, kappa, chosen
    rho and Gauss-Newton step; the rollouts are deterministic on a CPU), checks contact only on
    the episodes :func:`~.figures.paths_figure` draws, and raises ``ValueError`` naming the
    method and episodes if a re-evaluated episode differs from the record (every per-episode
    field: counts, contact steps and touching links exactly; the distances, from float32
    rollouts, to 1e-4 relative or absolute). Returns the episodes
    re-evaluated. (``nudge bench sphere --redraw-figures --out DIR``.)
    """
    from .figures import _pick

    record = json.loads((out / "sphere.json").read_text())
    task, robot = policy.task, policy.robot
    checker = BoxContactChecker()
    seeds, n = record["seeds"], record["n_episodes"]
    episodes = make_episodes(robot, task, n, seeds["episodes"], checker=checker)
    gn = record["gauss_newton_selection"]["chosen"]
    step = nudge.GaussNewtonStep(gain=gn["gain"], iters=gn["iters"])
    ms = table_methods(policy, record["kappa"], record["rho_selection"]["chosen"], step, d_safe=record["d_safe"])
    if [m.name for m in ms] != list(record["methods"]):
        raise ValueError(f"{out / 'sphere.json'} has the methods {list(record['methods'])}, this code builds "
                         f"{[m.name for m in ms]}: rerun `nudge bench sphere --out {out}`")
    drawn = _pick(record, 3)
    sub = Episodes(*(t[drawn] for t in (episodes.q_start, episodes.q_goal, episodes.p_goal, episodes.box_center,
                                        episodes.box_half)), episodes.seed)
    tcp, contact, qs = {}, {}, {}
    for m in ms:
        res = rollout(m, episodes, task, robot, seed=seeds["noise"], progress=False)
        ev = evaluate(Rollout(res.q[drawn], res.chunks[:, drawn]), sub, task, robot, checker)
        for key, got in ev["per_episode"].items():
            want = [record["methods"][m.name]["per_episode"][key][e] for e in drawn]
            same = [math.isclose(g, w, rel_tol=1e-4, abs_tol=1e-4) if isinstance(g, float) else g == w
                    for g, w in zip(got, want)]
            if not all(same):
                raise ValueError(f"{m.name}: episodes {drawn} re-evaluate to {key} = {got}, the record has {want}")
        T = res.q.shape[1] - 1
        tcp[m.name] = torch.zeros(n, T, 3, dtype=ev["tcp"].dtype)
        contact[m.name] = torch.zeros(n, T, dtype=torch.bool)
        tcp[m.name][drawn], contact[m.name][drawn], qs[m.name] = ev["tcp"], ev["contact"], res.q
        if progress:
            print(f"  {m.name}: episodes {drawn} as recorded", file=sys.stderr)
    write_figures(record, tcp, contact, qs, episodes, policy, out, checker)
    return drawn


QUICK_NOTE = ("quick mode: 8 episodes, a smoke test of the pipeline, not a result "
              "(the benchmark is `nudge bench sphere`, 200 episodes)")


def run(args: argparse.Namespace) -> int:
    """``nudge bench sphere`` with arguments checked by :meth:`.cli.Bench.check_arguments`."""
    torch.set_num_threads(args.threads)
    policy = SpherePolicy.load(args.policy) if args.policy else load_pretrained()
    if args.redraw_figures:
        redraw_figures(args.out, policy)
        print(f"redrew the figures in {args.out} from {args.out / 'sphere.json'}", file=sys.stderr)
        return 0
    n, nc = (8, 8) if args.quick else (args.episodes, args.calibration)
    if args.quick:
        print(QUICK_NOTE, file=sys.stderr)
    t0 = time.perf_counter()
    record = run_benchmark(policy, n, nc, seed=args.seed, sweep=() if args.quick else SWEEP)
    record["total_time_s"] = round(time.perf_counter() - t0, 1)
    command = command_line(args, Bench.add_arguments, "nudge bench sphere")
    write(record, args.out, command, policy, figures=not args.no_figures)
    if args.quick:
        print(f"{QUICK_NOTE}:")
    print(table(record))
    return 0
