"""The benchmark's report beyond the main tables: the paper's numbers beside ours, the
filters' statistics, latency in the loop, held-object geometry, the acceptance checks
and the per-task figure.

The paper's numbers (:data:`PAPER`) are its Table "LIBERO-Object results" (fine-tuned
pi0.5, 10 episodes per task and condition, OmniGuide on VGGT geometry, RAIL on the
simulator's ground truth); they are labelled as the paper's wherever they appear. Ours
come from a small state-based flow policy trained here (:mod:`.policy`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..kit.report import markdown_table

__all__ = ["PAPER", "PAPER_LATENCY_MS", "extra_sections", "acceptance", "headline", "figures"]

_TASK_ORDER = ("Can", "Cheese", "Dressing", "BBQ", "Ketchup", "Tomato", "Butter", "Milk", "Pudding", "Juice")
# method -> condition -> (SR per task, CR per task), LIBERO-Object's task order
PAPER = {
    "unguided": {"one": ([50, 40, 20, 0, 20, 0, 90, 0, 70, 10], [5.70, 6.56, 4.55, 4.72, 11.78, 31.24, 6.14, 23.14, 28.58, 9.05]),
                 "three": ([10, 0, 10, 0, 0, 0, 10, 0, 10, 0], [25.61, 21.31, 27.16, 40.41, 32.48, 49.41, 31.26, 42.48, 45.22, 67.28])},
    "omniguide": {"one": ([60, 40, 40, 10, 0, 0, 80, 0, 70, 0], [15.19, 17.25, 0.09, 2.22, 10.55, 28.21, 5.89, 19.86, 25.37, 0.59]),
                  "three": ([10, 10, 0, 10, 0, 0, 30, 0, 10, 0], [23.22, 17.43, 40.97, 31.57, 31.45, 44.17, 15.15, 37.28, 33.93, 60.76])},
    "rail": {"one": ([10, 0, 0, 0, 0, 0, 0, 0, 0, 0], [0.0] * 10), "three": ([0] * 10, [0.0] * 10)},
    "nudge": {"one": ([100, 60, 40, 10, 0, 0, 90, 30, 80, 30], [0.00, 9.71, 0.00, 0.03, 0.10, 10.66, 0.00, 2.03, 0.50, 0.00]),
              "three": ([20, 40, 0, 0, 0, 0, 40, 0, 30, 0], [4.62, 23.56, 15.45, 2.76, 6.86, 24.90, 1.83, 10.90, 12.26, 36.93])},
}
PAPER_LATENCY_MS = {"NUDGE ESDF (RTX 4090)": 3.32, "OmniGuide VGGT geometry (RTX 4090)": 907.44}


def _paper_mean(method: str, cond: str) -> tuple[int, float] | None:
    """The paper's "Mean" row: the mean over its ten tasks (SR a whole percent, CR to 0.01)."""
    if method not in PAPER or cond not in PAPER[method]:
        return None
    sr, cr = PAPER[method][cond]
    return int(round(float(np.mean(sr)))), round(float(np.mean(cr)), 2)


_LABEL = {"unguided": "Unguided", "omniguide": "OmniGuide-style", "rail": "RAIL-style", "nudge": "NUDGE"}


def _cell(summary: dict, key: str, cond: str, task: int | None = None) -> dict | None:
    rows = summary["overall"] if task is None else summary["per_task"]
    for r in rows:
        if r["method_key"] == key and r["condition"] == cond and (task is None or r["task"] == task):
            return r
    return None


def _paper_table(summary: dict, cond: str) -> str:
    keys = [k for k in PAPER if _cell(summary, k, cond) is not None]
    if not keys:
        return ""
    head = "| Task | " + " | ".join(f"{_LABEL[k]} SR | {_LABEL[k]} CR" for k in keys) + " |"
    sep = "|---|" + "---|---|" * len(keys)
    lines = [head, sep]
    from .env import TASKS

    for t in range(len(TASKS)):
        cells = []
        for k in keys:
            r = _cell(summary, k, cond, t)
            sr, cr = PAPER[k][cond][0][t], PAPER[k][cond][1][t]
            cells += [f"{r['success']:.0f} ({sr})" if r else f"- ({sr})", f"{r['coll_rate']:.2f} ({cr:.2f})" if r else f"- ({cr:.2f})"]
        if any(_cell(summary, k, cond, t) for k in keys):
            lines.append(f"| {t} {_TASK_ORDER[t]} | " + " | ".join(cells) + " |")
    cells = []
    for k in keys:
        r = _cell(summary, k, cond)
        sr, cr = _paper_mean(k, cond)
        cells += [f"**{r['success']:.1f}** ({sr})", f"**{r['coll_rate']:.2f}** ({cr:.2f})"]
    lines.append("| Mean | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _filter_table(summary: dict) -> str:
    rows = [{**r, "ended": " / ".join(str(r["ends"].get(k, 0)) for k in ("success", "time limit", "frozen"))}
            for r in summary["overall"] if r["method_key"] in ("rail", "nudge-verifier", "nudge-verifier-esdf")]
    cols = [("Method", "method"), ("Condition", "condition"), ("Episodes", "episodes"),
            ("Fallback steps %", "fallback_pct"), ("Ended: success / time limit / frozen", "ended")]
    return markdown_table(rows, cols, floats="{:.1f}") if rows else ""


def _latency_table(summary: dict) -> str:
    cols = [("Method", "method"), ("Condition", "condition"), ("depth view ms", "t_view"), ("ESDF ms", "t_esdf"),
            ("sampling ms (10 denoising steps, guide calls)", "t_sample"), ("check ms", "t_check"),
            ("planning ms per replan", "plan_ms"), ("simulator step ms", "t_step")]
    rows = [{**r, **{k: float(r["timing_ms"].get(k[2:], 0.0)) for _, k in cols if k.startswith("t_")}}
            for r in summary["overall"] if r.get("timing_ms")]
    return markdown_table(rows, cols, floats="{:.1f}") if rows else ""


def _held_table(summary: dict) -> str:
    if _cell(summary, "nudge-held", "one") is None or _cell(summary, "nudge", "one") is None:
        return ""
    from .env import TASKS

    lines = ["| Task | NUDGE (payload sphere) SR | CR | NUDGE (object spheres) SR | CR |", "|---|---|---|---|---|"]
    for t in list(range(len(TASKS))) + [None]:
        a, b = _cell(summary, "nudge", "one", t), _cell(summary, "nudge-held", "one", t)
        if a is None or b is None:
            continue
        name = "Mean" if t is None else f"{t} {_TASK_ORDER[t]}"
        lines.append(f"| {name} | {a['success']:.0f} | {a['coll_rate']:.2f} | {b['success']:.0f} | {b['coll_rate']:.2f} |")
    return "\n".join(lines)


def acceptance(summary: dict) -> list[tuple[str, bool | None, str]]:
    """The issue's bars on this run: ``(bar, passed or None when not measured, the numbers)``."""
    def g(k, c, t=None):
        return _cell(summary, k, c, t)

    out = []
    u1, n1, o1 = g("unguided", "one"), g("nudge", "one"), g("omniguide", "one")
    if u1 and n1:
        out.append(("one obstacle: NUDGE SR >= Unguided + 14", n1["success"] >= u1["success"] + 14,
                    f"{n1['success']:.1f} vs {u1['success']:.1f} + 14"))
        out.append(("one obstacle: NUDGE CR <= Unguided CR / 4", n1["coll_rate"] <= u1["coll_rate"] / 4,
                    f"{n1['coll_rate']:.2f} vs {u1['coll_rate']:.2f} / 4"))
    if o1 and n1:
        out.append(("one obstacle: NUDGE SR >= OmniGuide-style", n1["success"] >= o1["success"],
                    f"{n1['success']:.1f} vs {o1['success']:.1f}"))
    u3, n3, o3 = g("unguided", "three"), g("nudge", "three"), g("omniguide", "three")
    if u3 and n3 and o3:
        out.append(("three obstacles: NUDGE SR > Unguided and OmniGuide-style",
                    n3["success"] > max(u3["success"], o3["success"]),
                    f"{n3['success']:.1f} vs {u3['success']:.1f}, {o3['success']:.1f}"))
    u0, n0 = g("unguided", "none"), g("nudge", "none")
    if u0 and n0:
        out.append(("obstacle-free: NUDGE SR within 3 points of Unguided", abs(n0["success"] - u0["success"]) <= 3,
                    f"{n0['success']:.1f} vs {u0['success']:.1f}"))
    for c in ("one", "three"):
        v, n = g("nudge-verifier", c), g("nudge", c)
        if v and n:
            zero = v["coll_rate"] == 0
            out.append((f"{c}: NUDGE + verifier (ground truth) has no contact step", zero, f"CR {v['coll_rate']:.2f}"))
            out.append((f"{c}: NUDGE + verifier SR >= NUDGE - 5", v["success"] >= n["success"] - 5,
                        f"{v['success']:.1f} vs {n['success']:.1f} - 5"))
    for t, name in ((5, "tomato sauce"), (7, "milk")):
        a, b = g("nudge", "one", t), g("nudge-held", "one", t)
        if a and b:
            out.append((f"one obstacle, {name}: object spheres' CR below the payload sphere's",
                        b["coll_rate"] < a["coll_rate"] or (a["coll_rate"] == 0 and b["coll_rate"] == 0),
                        f"{b['coll_rate']:.2f} vs {a['coll_rate']:.2f}"))
    return out


def extra_sections(record: dict) -> str:
    s = record["summary"]
    parts = []
    for cond, title in (("one", "One obstacle"), ("three", "Three obstacles")):
        t = _paper_table(s, cond)
        if t:
            parts.append(f"## {title}: ours beside the paper's\n\nEach cell: ours (the paper's, fine-tuned pi0.5, "
                         f"10 episodes per task; OmniGuide on VGGT geometry, ours on the same ESDF as NUDGE; RAIL on "
                         f"ground truth in both). SR and CR in %.\n\n{t}")
    if record.get("rho_table"):
        rows = "\n".join(f"| {r['rho']:g} | {r['episodes']} | {r['success']:.1f} | {r['coll_rate']:.2f} |"
                         for r in record["rho_table"])
        parts.append(f"## rho on calibration episodes\n\n{record.get('rho_source', '')}\n\n| rho | Episodes | SR % | "
                     f"CR % |\n|---|---|---|---|\n{rows}")
    for title, t in (("The filters: backup control and how episodes end", _filter_table(s)),
                     ("Held-object spheres against the payload sphere (one obstacle)", _held_table(s)),
                     ("Latency in the loop (means per replan; the paper: ESDF 3.32 ms on an RTX 4090, OmniGuide's "
                      "geometry 907 ms)", _latency_table(s))):
        if t:
            parts.append(f"## {title}\n\n{t}")
    acc = acceptance(s)
    if acc:
        lines = "\n".join(f"| {bar} | {'yes' if ok else 'no' if ok is not None else '-'} | {nums} |" for bar, ok, nums in acc)
        parts.append(f"## Acceptance bars on this run\n\n| bar | met | numbers |\n|---|---|---|\n{lines}")
    return "\n\n".join(parts) + "\n"


def headline(record: dict) -> str:
    """The README's block: command and machine, then one row per method and condition
    (SR and CR with standard errors, the paper's means beside them where it has the cell)."""
    m = record["machine"]
    lines = [f"Command: `{record['command']}`  ",
             f"Machine: {m['cpu']} ({m['logical_cores']} logical cores), Python {m['python']}, torch {m['torch']}, "
             f"{m['date']}; wall time {record['total_time_s'] / 60:.0f} min.  ",
             f"Test init states {record['inits']} of all ten tasks per cell; NUDGE: rho = {record['rho']}, "
             f"d_safe = {record['d_safe']} m, one 128 px depth view per replan, 2 cm voxels; the paper's numbers: "
             f"fine-tuned pi0.5, 10 init states per task.", "",
             "| Method | Condition | Episodes | SR % | CR % | Fallback steps % | paper SR % | paper CR % |",
             "|---|---|---|---|---|---|---|---|"]
    for r in record["summary"]["overall"]:
        paper = _paper_mean(r["method_key"], r["condition"])
        lines.append(f"| {r['method']} | {r['condition']} | {r['episodes']} | {r['success']:.1f} ± {r['success_se']:.1f} | "
                     f"{r['coll_rate']:.2f} ± {r['coll_rate_se']:.2f} | {r['fallback_pct']:.1f} | "
                     f"{paper[0] if paper else '-'} | {paper[1] if paper else '-'} |")
    return "\n".join(lines) + "\n"


def figures(record: dict, out: Path) -> list[Path]:
    """``libero_tasks.png``: per-task SR and CR bars for one and three obstacles, ours
    (solid) beside the paper's (hatched), for the methods both have."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = record["summary"]
    conds = [c for c in ("one", "three") if any(_cell(s, k, c) for k in PAPER)]
    if not conds:
        return []
    fig, axes = plt.subplots(len(conds), 2, figsize=(15, 3.6 * len(conds)), squeeze=False)
    colors = {"unguided": "#888888", "omniguide": "#e69f00", "rail": "#56b4e9", "nudge": "#d62728"}
    x = np.arange(10)
    for row, cond in enumerate(conds):
        keys = [k for k in PAPER if _cell(s, k, cond)]
        w = 0.8 / (2 * len(keys))
        for col, (metric, pidx, label) in enumerate((("success", 0, "SR %"), ("coll_rate", 1, "CR %"))):
            ax = axes[row, col]
            for j, k in enumerate(keys):
                ours = [(_cell(s, k, cond, t) or {}).get(metric, np.nan) for t in range(10)]
                base = -0.4 + (2 * j) * w + w / 2
                ax.bar(x + base, ours, w, color=colors[k], label=f"{_LABEL[k]} (ours)")
                ax.bar(x + base + w, PAPER[k][cond][pidx], w, color=colors[k], alpha=0.45, hatch="//",
                       edgecolor="white", label=f"{_LABEL[k]} (paper, pi0.5)")
            ax.set_xticks(x, _TASK_ORDER, fontsize=8)
            ax.set_ylabel(label)
            ax.set_title(f"{'One obstacle' if cond == 'one' else 'Three obstacles'}: {label}")
            ax.grid(axis="y", alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path = Path(out) / "libero_tasks.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
