"""The solver study's ``summary.json`` and ``report.md``, from its ``results.jsonl`` records.

A record is one trial × solver (see ``fruitninja.bench.solvers.run_pair``). Rates are fractions in [0, 1]
over the trials that ran (``errors`` counts the ones that raised); times in s, speeds in m/s.
"""

from __future__ import annotations

import re
from collections import Counter

import numpy as np

PAPER_TABLE = {
    # §IV.4 (20 trials) and the notebook rerun on this kind of machine (paper-method.md).
    "ik": {"paper (20 trials)": {"solver_success_rate": 0.45, "hit_rate": 0.45},
           "notebook rerun, 20 trials": {"solver_success_rate": 0.45, "hit_rate": 0.45,
                                         "solve_time_median_s": 0.010, "solve_time_p95_s": 0.024},
           "notebook rerun, 50 trials": {"solver_success_rate": 0.38, "hit_rate": 0.38,
                                         "solve_time_median_s": 0.012, "solve_time_p95_s": 0.021}},
    "kto": {"paper (20 trials)": {"solver_success_rate": 1.00, "hit_rate": 0.75},
            "notebook rerun, 20 trials": {"solver_success_rate": 1.00, "hit_rate": 0.80,
                                          "solve_time_median_s": 0.038, "solve_time_p95_s": 0.117},
            "notebook rerun, 50 trials": {"solver_success_rate": 1.00, "hit_rate": 0.76,
                                          "solve_time_median_s": 0.032, "solve_time_p95_s": 0.109}},
}
"""The paper's solver table and its notebook's rerun, per solver family."""

SUMMARY_KEYS = ("trials", "errors", "solver_success_rate", "hit_rate", "slice_rate", "bump_rate",
                "solve_time_median_s", "solve_time_p95_s", "solve_time_mean_s", "peak_blade_speed_median_mps",
                "peak_blade_speed_max_mps", "limit_violations", "limit_violations_by_kind",
                "plans_per_trial_mean", "wall_time_median_s", "failure_reasons")
"""Keys of each solver's entry in ``summary.json`` (the first ones are fixed by the issue)."""

ISSUE_TARGETS = {"ik": {"solve_time_median_s": 0.020}, "kto": {"solve_time_median_s": 0.050}}
"""The issue's solve-time targets for our planners (s); success ≥ 99 %, hit ≥ 98 %, no limit violations."""


def latest_records(records: list[dict], solvers: list[str], trials: int) -> dict[str, list[dict]]:
    """Per solver, one record per trial in ``range(trials)``: the ok one if any, else the last error."""
    chosen: dict[tuple[str, int], dict] = {}
    for record in records:
        key = (record.get("solver"), record.get("trial"))
        if key[0] not in solvers or not isinstance(key[1], int) or not 0 <= key[1] < trials:
            continue
        if key in chosen and chosen[key].get("status") == "ok" and record.get("status") != "ok":
            continue
        chosen[key] = record
    return {solver: [chosen[(solver, t)] for t in range(trials) if (solver, t) in chosen]
            for solver in solvers}


def summarize_solver(records: list[dict]) -> dict:
    """The summary entry of one solver from its trial records."""
    ok = [r for r in records if r.get("status") == "ok"]
    errors = len(records) - len(ok)
    if not ok:
        return {key: None for key in SUMMARY_KEYS} | {"trials": 0, "errors": errors, "limit_violations": 0,
                                                      "failure_reasons": {}}

    def rate(name: str) -> float:
        return float(np.mean([bool(r[name]) for r in ok]))

    solve = np.array([r["solve_time_s"] for r in ok])
    peaks = np.array([r["peak_blade_speed_mps"] for r in ok])
    kinds = ("position", "velocity", "torque")
    reasons = Counter(_reason(r) for r in ok if not r["solver_success"])
    return {
        "trials": len(ok),
        "errors": errors,
        "solver_success_rate": rate("solver_success"),
        "hit_rate": rate("hit"),
        "slice_rate": rate("sliced"),
        "bump_rate": float(np.mean([r["outcome"] == "bumped" for r in ok])),
        "solve_time_median_s": float(np.median(solve)),
        "solve_time_p95_s": float(np.percentile(solve, 95)),
        "solve_time_mean_s": float(np.mean(solve)),
        "peak_blade_speed_median_mps": float(np.median(peaks)),
        "peak_blade_speed_max_mps": float(np.max(peaks)),
        "limit_violations": int(sum(not r["within_limits"] for r in ok)),
        "limit_violations_by_kind": {k: int(sum(r["limit_violations"][k] > 0 for r in ok)) for k in kinds},
        "plans_per_trial_mean": float(np.mean([len(r["plans"]) for r in ok])),
        "wall_time_median_s": float(np.median([r["wall_time_s"] for r in ok])),
        "failure_reasons": dict(reasons.most_common()),
    }


def _reason(record: dict) -> str:
    plans = record.get("plans") or []
    if not plans:
        return "no plan was asked for"
    # Numbers differ from trial to trial; the reason is the words.
    return re.sub(r"-?\d+(\.\d+)?", "#", plans[-1].get("message") or "failed")


def summarize(records: list[dict], solvers: list[str], trials: int, study: dict) -> dict:
    """The ``summary.json`` document: ``{"study": ..., "solvers": {name: entry}}``."""
    per_solver = latest_records(records, solvers, trials)
    return {"study": {**study, "trials_requested": trials, "solvers": list(solvers)},
            "solvers": {solver: summarize_solver(per_solver[solver]) for solver in solvers}}


# --------------------------------------------------------------------------------------------------
def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f}%"


def _ms(x: float | None) -> str:
    return "–" if x is None else f"{1000 * x:.1f} ms"


def _ratio(ours: float | None, theirs: float | None) -> str:
    if ours is None or theirs is None or theirs == 0:
        return "–"
    return f"{ours / theirs:.2f}×"


def _fmt(key: str, value: float | None) -> str:
    return _ms(value) if key.endswith("_s") else _pct(value)


def render_report(summary: dict, plots: dict[str, str], command: str, partial_note: str = "") -> str:
    """``report.md``: the paper's table and this study's side by side, failure reasons, and the plots."""
    study = summary["study"]
    solvers = summary["solvers"]
    lines = [
        "# Solver study",
        "",
        f"`{command}`",
        "",
        f"{study['trials_requested']} trials, seeds {study['seed']}…"
        f"{study['seed'] + study['trials_requested'] - 1}"
        f" (trial i = seed {study['seed']} + i, the same fruit for every solver); the planner is handed "
        + ("the camera's perception." if study["perception"] else "the true fruit state, as in the paper."),
        "Hit = any blade contact (the paper's measure); sliced = a real cut (edge first, fast enough).",
        "Solver success = the planner delivered a swing the arm ran (one plan per trial with the oracle).",
        "Solve time = every planning step of the trial (all plans and retries). Limit violations = trials",
        "whose executed motion left the iiwa 7's joint position, velocity or torque limits.",
    ]
    if partial_note:
        lines += ["", f"**{partial_note}**"]
    lines += ["", "## This study", "",
              "| solver | trials | solver success | hit rate | slice rate | median solve | p95 solve "
              "| peak blade speed (median) | limit violations | errors |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in solvers.items():
        peak = s["peak_blade_speed_median_mps"]
        peak_text = "–" if peak is None else f"{peak:.2f} m/s"
        lines.append(f"| {name} | {s['trials']} | {_pct(s['solver_success_rate'])} | {_pct(s['hit_rate'])} | "
                     f"{_pct(s['slice_rate'])} | {_ms(s['solve_time_median_s'])} | "
                     f"{_ms(s['solve_time_p95_s'])} | {peak_text} | {s['limit_violations']} | "
                     f"{s['errors']} |")

    lines += ["", "## Side by side with the paper", "",
              "Ours ÷ the paper's planner, on the same fruit in this study, and ÷ the paper's own numbers "
              "(§IV.4; the notebook rerun for solve times). Higher is better for the rates, lower for the "
              "times.",
              ""]
    for family in ("ik", "kto"):
        paper_name = f"paper-{family}"
        reference = PAPER_TABLE[family]
        columns = list(reference)
        header = (f"| {family.upper()} | " + " | ".join(columns)
                  + f" | {paper_name} (here) | {family} (here) | {family} ÷ {paper_name} "
                  f"| {family} ÷ paper |")
        lines += [header, "|---" * (len(columns) + 5) + "|"]
        ours = solvers.get(family, {})
        theirs = solvers.get(paper_name, {})
        for key, label in (("solver_success_rate", "solver success"), ("hit_rate", "hit rate"),
                           ("slice_rate", "slice rate"), ("solve_time_median_s", "median solve"),
                           ("solve_time_p95_s", "p95 solve")):
            published = [reference[c].get(key) for c in columns]
            best_published = next((v for v in published if v is not None), None)
            if key.startswith("solve_time"):
                best_published = reference["notebook rerun, 50 trials"].get(key)
            cells = [_fmt(key, v) for v in published]
            lines.append(f"| {label} | " + " | ".join(cells)
                         + f" | {_fmt(key, theirs.get(key))} | {_fmt(key, ours.get(key))} | "
                         f"{_ratio(ours.get(key), theirs.get(key))} | "
                         f"{_ratio(ours.get(key), best_published)} |")
        lines.append("")

    lines += ["## Why plans failed", "", "| solver | reason (last plan of the trial) | trials |",
              "|---|---|---|"]
    any_reason = False
    for name, s in solvers.items():
        for reason, count in (s.get("failure_reasons") or {}).items():
            lines.append(f"| {name} | {reason} | {count} |")
            any_reason = True
    if not any_reason:
        lines.append("| – | every plan succeeded | – |")
    lines += ["", "Trials whose motion left the limits, by kind (a trial may count in several):", "",
              "| solver | position | velocity | torque |", "|---|---|---|---|"]
    for name, s in solvers.items():
        kinds = s.get("limit_violations_by_kind") or {}
        lines.append(f"| {name} | {kinds.get('position', '–')} | {kinds.get('velocity', '–')} | "
                     f"{kinds.get('torque', '–')} |")

    targets = []
    for name, limit in ISSUE_TARGETS.items():
        s = solvers.get(name)
        if not s or not s["trials"]:
            continue
        checks = [("success ≥ 99%", s["solver_success_rate"] >= 0.99), ("hit ≥ 98%", s["hit_rate"] >= 0.98),
                  ("0 limit violations", s["limit_violations"] == 0),
                  (f"median solve ≤ {1000 * limit['solve_time_median_s']:.0f} ms",
                   s["solve_time_median_s"] <= limit["solve_time_median_s"])]
        targets.append(f"- `{name}`: " + ", ".join(f"{text} {'✓' if ok else '✗'}" for text, ok in checks))
    if targets:
        lines += ["", "## The issue's targets for our planners", "", *targets]

    lines += ["", "## Plots", ""]
    for title, filename in plots.items():
        lines += [f"### {title}", "", f"![{title}]({filename})", ""]
    return "\n".join(lines).rstrip() + "\n"
