"""Figures 7-9 of the paper, redrawn with ours and the baselines (matplotlib, headless)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

EVENT_KINDS = ("add_target", "add_no_fly_zone", "set_priority")
MODULES = ("world", "decision", "task_planning", "path_planning", "trajectory", "validation")


def _bars(
    ax: Any, labels: list[str], rates: list[dict[str, Any]], colour: str, offset: float, width: float, name: str
) -> None:
    xs = [k + offset for k in range(len(labels))]
    vals = [100 * r["rate"] if r["n"] else 0.0 for r in rates]
    err = [
        [max(0.0, 100 * (r["rate"] - r["lo"])) if r["n"] else 0 for r in rates],
        [max(0.0, 100 * (r["hi"] - r["rate"])) if r["n"] else 0 for r in rates],
    ]
    ax.bar(xs, vals, width, yerr=err, capsize=3, color=colour, label=name)


COLOURS = {"ours": "tab:blue", "fixed": "tab:red", "regenerate": "tab:green", "distance": "tab:orange", "paper": "0.6"}


def draw_figures(out: Path, records: list[dict[str, Any]], summary: dict[str, Any], paper: dict[str, Any]) -> None:
    _fig7(out / "fig7.png", records, summary, paper)
    _fig8(out / "fig8.png", records, summary)
    _fig9(out / "fig9.png", summary, paper)


def _fig7(path: Path, records: list[dict[str, Any]], s: dict[str, Any], paper: dict[str, Any]) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    strategies = s["strategies"]
    cats = ["basic", "complex", "dynamic"]
    width = 0.8 / (len(strategies) + 1)
    for k, st in enumerate(strategies):
        _bars(a, cats, [s["by_strategy"][st]["by_category"][c] for c in cats], COLOURS[st], k * width, width, st)
    a.axhline(100 * paper["completion"], color=COLOURS["paper"], ls="--", label="paper, all (94%)")
    a.set_xticks([k + 0.4 - width / 2 for k in range(len(cats))], cats)
    a.set_ylabel("missions completed (%), 95% Wilson")
    a.set_title("(a) mission completion, judged from the trace")
    a.set_ylim(0, 110)
    a.legend(fontsize=7)
    for st in strategies:
        xs = [
            r["planning_ms"]["total"] for r in records if r["strategy"] == st and not r.get("tag") and r["planning_ms"]
        ]
        if xs:
            b.hist(xs, bins=20, alpha=0.5, color=COLOURS[st], label=st)
    b.axvline(paper["planning_s"] * 1e3, color=COLOURS["paper"], ls="--", label="paper mean 1800 ms")
    b.set_xscale("log")
    b.set_xlabel("initial planning time (ms, agent on one core at nice 10)")
    b.set_ylabel("missions")
    b.set_title("(b) planning time distribution")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig8(path: Path, records: list[dict[str, Any]], s: dict[str, Any]) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    markers = {"basic": "o", "complex": "s", "dynamic": "^"}
    ours = s["strategies"][0]
    for c, m in markers.items():
        pts = [
            (r["tree"]["nodes"], r["tree"]["depth"])
            for r in records
            if r["strategy"] == ours and r["category"] == c and r["tree"]["nodes"] and not r.get("tag")
        ]
        if pts:
            a.scatter([p[0] for p in pts], [p[1] for p in pts], marker=m, alpha=0.6, label=c, zorder=3)
    a.axhspan(2, 4, color="0.9", label="paper: 2-4 levels, 4-12 nodes", zorder=0)
    a.set_xlabel("goal-tree nodes")
    a.set_ylabel("goal-tree depth (levels)")
    a.set_title(f"(a) tree depth vs size ({ours})")
    a.legend(fontsize=7)
    strategies = s["strategies"]
    width = 0.8 / len(strategies)
    for k, st in enumerate(strategies):
        med = [s["by_strategy"][st]["planning_module_ms"][m]["median"] for m in MODULES]
        b.bar(
            [j + k * width for j in range(len(MODULES))],
            [0 if math.isnan(v) else v for v in med],
            width,
            color=COLOURS[st],
            label=st,
        )
    b.set_xticks([j + 0.4 - width / 2 for j in range(len(MODULES))], MODULES, rotation=20, fontsize=8)
    b.set_ylabel("median ms")
    b.text(0.02, 0.98, "paper: decision 400-900 ms, task 300-600 ms, path 200-300 ms", transform=b.transAxes,
           va="top", fontsize=8)
    b.set_title("(b) computation time by module")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig9(path: Path, s: dict[str, Any], paper: dict[str, Any]) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    strategies = s["strategies"]
    width = 0.8 / (len(strategies) + 1)
    for k, st in enumerate(strategies):
        _bars(
            a,
            list(EVENT_KINDS),
            [s["by_strategy"][st]["replan"][e] for e in EVENT_KINDS],
            COLOURS[st],
            k * width,
            width,
            st,
        )
    a.bar(
        [j + len(strategies) * width for j in range(3)],
        [100 * paper["replan"][e] for e in EVENT_KINDS],
        width,
        color=COLOURS["paper"],
        label="paper",
    )
    a.set_xticks([j + 0.4 - width / 2 for j in range(3)], EVENT_KINDS, fontsize=8)
    a.set_ylabel("events carried out (%), judged from the trace")
    a.set_ylim(0, 110)
    a.set_title("(a) replanning success by change type")
    a.legend(fontsize=7)
    cats = ["basic", "complex"]
    series = [(st, [s["by_strategy"][st]["path_ratio"][c]["median"] for c in cats]) for st in strategies]
    series.append(("distance sorting (computed)", [s["distance_vs_optimum"][c]["median"] for c in cats]))
    series.append(("paper", [paper["path_basic"], paper["path_complex"]]))
    width = 0.8 / len(series)
    for k, (name, vals) in enumerate(series):
        b.bar(
            [j + k * width for j in range(2)],
            [0 if math.isnan(v) else 100 * v for v in vals],
            width,
            color=COLOURS.get(name, "tab:purple" if "computed" in name else "0.6"),
            label=name,
        )
    b.axhline(100, color="k", lw=0.8)
    b.set_xticks([j + 0.4 - width / 2 for j in range(2)], ["no obstacles (basic)", "obstacles (complex)"])
    b.set_ylabel("planned path / exact optimum (%), median")
    b.set_ylim(90, None)
    b.set_title("(b) path length against the optimum")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
