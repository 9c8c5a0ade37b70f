"""Reports from a results store (runs/NAME/trials.jsonl): the paper's tables, plots, and paired
comparisons of two runs.

- `table(rows)`: per condition and task, the paper's Table I / II columns (planning s, total s
  and hand actions as mean +- std over the successes, success n/N) with the paper's numbers beside
  where it has them; as a rich table, Markdown or CSV.
- `compare(rows_a, rows_b)`: trials paired by (task, seed, clearance); the success difference with
  the exact McNemar test on the discordant pairs and a bootstrap interval, and the paired median
  difference of task time over the pairs both inserted, with its bootstrap interval. It says
  plainly when the difference is within noise.
- `plot(rows, path)`: success per condition and task, and the task-time distributions (PNG).
"""
from __future__ import annotations

import csv
import io
import math
import pathlib
from dataclasses import dataclass

import numpy as np

from tightfit.experiments.sweep import RunStore

# The paper's Table I (full system) and Table II (success out of 12), docs/facts.md.
PAPER_TABLE_I = {
    "small_circle": {"planning": (4.1, 0.92), "total": (94.8, 10.78), "hand_actions": (48.9, 8.76), "success": 10},
    "large_circle": {"planning": (3.5, 0.52), "total": (88.8, 11.54), "hand_actions": (44.9, 9.10), "success": 11},
    "pear": {"planning": (4.0, 1.05), "total": (77.9, 10.34), "hand_actions": (35.2, 8.62), "success": 9},
    "triangle": {"planning": (3.7, 2.08), "total": (90.9, 14.00), "hand_actions": (27.4, 4.60), "success": 8},
    "rectangle": {"planning": (6.2, 3.53), "total": (106.4, 23.43), "hand_actions": (40.9, 5.90), "success": 9},
}
ALPHA = 0.05  # the comparisons' level: 95 % intervals, a difference at p < 0.05


def load(run: str | pathlib.Path) -> list[dict]:
    """The rows of a run: a run folder (runs/NAME), its trials.jsonl, or a bare name under runs/."""
    path = pathlib.Path(run)
    if not path.exists() and not path.is_absolute() and (pathlib.Path("runs") / path).exists():
        path = pathlib.Path("runs") / path
    if path.is_dir():
        rows = RunStore(path).rows()
    elif path.exists():
        rows = RunStore(path.parent).rows() if path.name == "trials.jsonl" else _read_jsonl(path)
    else:
        raise FileNotFoundError(f"no run at {run} (a folder under runs/ or its trials.jsonl)")
    if not rows:
        raise ValueError(f"{run}: no finished trials yet")
    return rows


def _read_jsonl(path: pathlib.Path) -> list[dict]:
    import json

    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def _ms(values: list[float]) -> tuple[float, float]:
    return (float(np.mean(values)), float(np.std(values))) if values else (math.nan, math.nan)


def table_rows(rows: list[dict]) -> list[dict]:
    """One summary per (condition, task), in the order first seen."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["condition"], r["task"]), []).append(r)
    out = []
    for (cond, task), rs in groups.items():
        ok = [r for r in rs if r["success"]]
        fails: dict[str, int] = {}
        for r in rs:
            if not r["success"]:
                fails[r["outcome"]] = fails.get(r["outcome"], 0) + 1
        out.append({"condition": cond, "task": task, "trials": len(rs), "success": len(ok),
                    "planning_s": _ms([r["planning_s"] for r in rs]),
                    "total_s": _ms([r["total_s"] for r in ok]),
                    "total_s_median": float(np.median([r["total_s"] for r in ok])) if ok else math.nan,
                    "hand_actions": _ms([r["hand_actions"] for r in ok]), "failures": fails,
                    "paper": PAPER_TABLE_I.get(task)})
    return out


def _pm(v: tuple[float, float], digits: int = 1) -> str:
    return "-" if math.isnan(v[0]) else f"{v[0]:.{digits}f} ± {v[1]:.{digits}f}"


COLUMNS = ("condition", "task", "planning (s)", "total (s)", "median (s)", "hand actions", "success",
           "paper total (s)", "paper success", "failures")


def _cells(t: dict) -> list[str]:
    p = t["paper"]
    return [t["condition"], t["task"], _pm(t["planning_s"], 2), _pm(t["total_s"]),
            "-" if math.isnan(t["total_s_median"]) else f"{t['total_s_median']:.1f}", _pm(t["hand_actions"]),
            f"{t['success']}/{t['trials']}", _pm(p["total"]) if p else "", f"{p['success']}/12" if p else "",
            ", ".join(f"{k} {v}" for k, v in sorted(t["failures"].items()))]


def table(rows: list[dict], fmt: str = "markdown") -> str:
    """The table as Markdown, CSV, or rich's text rendering ("rich")."""
    body = [_cells(t) for t in table_rows(rows)]
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(COLUMNS)
        w.writerows(body)
        return buf.getvalue()
    if fmt == "markdown":
        lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
        lines += ["| " + " | ".join(c) + " |" for c in body]
        return "\n".join(lines) + "\n"
    if fmt == "rich":
        from rich.console import Console
        from rich.table import Table

        tab = Table(title="trials: ours beside the paper's Table I (mean ± std over the successes)")
        for c in COLUMNS:
            tab.add_column(c)
        for c in body:
            tab.add_row(*c)
        console = Console(record=True, width=160)
        console.print(tab)
        return console.export_text()
    raise ValueError(f"unknown format {fmt!r}: choose rich, markdown or csv")


@dataclass
class Comparison:
    pairs: int
    success_a: int
    success_b: int
    a_only: int  # pairs A inserted and B did not
    b_only: int
    mcnemar_p: float
    success_diff: float  # (B - A) / pairs
    success_diff_ci: tuple[float, float]
    time_pairs: int  # pairs both inserted
    time_diff_median_s: float  # median of B - A over those
    time_diff_ci_s: tuple[float, float]
    b_faster: int
    verdict: str

    def text(self, name_a: str = "A", name_b: str = "B") -> str:
        lo, hi = self.success_diff_ci
        tlo, thi = self.time_diff_ci_s
        return (f"{self.pairs} pairs (task, seed): {name_a} {self.success_a}/{self.pairs}, {name_b} "
                f"{self.success_b}/{self.pairs}; discordant {self.a_only} ({name_a} only) / {self.b_only} ({name_b} only), "
                f"exact McNemar p = {self.mcnemar_p:.3g}; success difference {name_b} - {name_a} "
                f"{self.success_diff:+.3f} (95 % bootstrap [{lo:+.3f}, {hi:+.3f}])\n"
                f"task time over the {self.time_pairs} pairs both inserted: median {name_b} - {name_a} "
                f"{self.time_diff_median_s:+.1f} s (95 % bootstrap [{tlo:+.1f}, {thi:+.1f}]), {name_b} faster in "
                f"{self.b_faster}\nverdict: {self.verdict}")


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p: the discordant pairs binomial(b + c, 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def compare(rows_a: list[dict], rows_b: list[dict], resamples: int = 10000, seed: int = 0) -> Comparison:
    """Pair the two runs' trials by (task, seed, clearance) and compare (see the module)."""
    def keyed(rows):
        conds = {r["condition"] for r in rows}
        if len(conds) > 1:
            raise ValueError(f"a run with several conditions ({', '.join(sorted(conds))}): compare one "
                             "condition of each (compare's --condition-a/--condition-b)")
        return {(r["task"], r["seed"], r["clearance_m"]): r for r in rows}

    a, b = keyed(rows_a), keyed(rows_b)
    keys = sorted(set(a) & set(b))
    if not keys:
        raise ValueError("the two runs share no (task, seed, clearance): nothing to pair")
    sa = np.array([a[k]["success"] for k in keys], dtype=bool)
    sb = np.array([b[k]["success"] for k in keys], dtype=bool)
    a_only, b_only = int((sa & ~sb).sum()), int((~sa & sb).sum())
    p = mcnemar_exact(a_only, b_only)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(keys), size=(resamples, len(keys)))
    d = (sb.astype(float) - sa.astype(float))
    boot = d[idx].mean(axis=1)
    ci = (float(np.quantile(boot, ALPHA / 2)), float(np.quantile(boot, 1 - ALPHA / 2)))
    both = [k for k in keys if a[k]["success"] and b[k]["success"]]
    dt = np.array([b[k]["total_s"] - a[k]["total_s"] for k in both])
    if len(dt):
        med = float(np.median(dt))
        tboot = np.median(dt[rng.integers(0, len(dt), size=(resamples, len(dt)))], axis=1)
        tci = (float(np.quantile(tboot, ALPHA / 2)), float(np.quantile(tboot, 1 - ALPHA / 2)))
    else:
        med, tci = math.nan, (math.nan, math.nan)
    faster = int((dt < 0).sum()) if len(dt) else 0
    parts = []
    if p < ALPHA:
        parts.append(f"B {'drops' if b_only < a_only else 'gains'} insertions: {abs(b_only - a_only)} of "
                     f"{len(keys)} pairs (p = {p:.3g})")
    else:
        parts.append(f"no difference in success (within noise: p = {p:.2g}, {a_only + b_only} discordant pairs)")
    if len(dt) and not (tci[0] <= 0.0 <= tci[1]):
        parts.append(f"B is {'faster' if med < 0 else 'slower'} by a median {abs(med):.1f} s")
    elif len(dt):
        parts.append("no difference in task time (its interval holds 0)")
    return Comparison(pairs=len(keys), success_a=int(sa.sum()), success_b=int(sb.sum()), a_only=a_only, b_only=b_only,
                      mcnemar_p=p, success_diff=float(d.mean()), success_diff_ci=ci, time_pairs=len(dt),
                      time_diff_median_s=med, time_diff_ci_s=tci, b_faster=faster, verdict="; ".join(parts))


def plot(rows: list[dict], path: pathlib.Path) -> pathlib.Path:
    """Success per condition and task (bars) and task times of the successes (points), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = table_rows(rows)
    conds = list(dict.fromkeys(t["condition"] for t in summary))
    tasks = list(dict.fromkeys(t["task"] for t in summary))
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(11, 4))
    w = 0.8 / max(1, len(conds))
    x = np.arange(len(tasks))
    for i, c in enumerate(conds):
        by_task = {t["task"]: t for t in summary if t["condition"] == c}
        frac = [by_task[k]["success"] / by_task[k]["trials"] if k in by_task else 0.0 for k in tasks]
        bars = ax_s.bar(x + i * w, frac, w, label=c)
        ax_s.bar_label(bars, labels=[f"{by_task[k]['success']}/{by_task[k]['trials']}" if k in by_task else ""
                                     for k in tasks], fontsize=7)
        for j, k in enumerate(tasks):
            times = [r["total_s"] for r in rows if r["condition"] == c and r["task"] == k and r["success"]]
            ax_t.scatter(np.full(len(times), j + i * w), times, s=12, color=bars.patches[0].get_facecolor())
    ax_s.set(ylabel="fraction inserted", ylim=(0, 1.1), title="success")
    ax_t.set(ylabel="task time of the successes (simulated s)", title="task time")
    for ax in (ax_s, ax_t):
        ax.set_xticks(x + 0.4 - w / 2, [k.replace("_", " ") for k in tasks])
    ax_s.legend(fontsize=8)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
