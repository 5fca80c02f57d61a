"""docs/studies.md's tables, written from sweep directories' runs.csv (never by hand).

    ciddp sweep runs/sweeps/rho_schedule_hop_in_place.toml --workers 2 --out DIR
    python docs/studies_tables.py DIR [DIR ...]     # one Markdown table per directory

Per value of the sweep's first axis (one row for a sweep without axes): the runs, how many meet
the gait's criteria (the sweep's success conditions) with the rate's Wilson 95 % interval, the
failed updates (their sum over the runs, of all updates, and the per-run maximum), the runs with
any failed update, the median over the runs of each run's median plan cost (J of the hard
rollout: comparable across relaxations), the failed start-ups, the median start-up plan cost, the
median over the runs of the first second's tracking RMS, and the gait patterns. A sweep whose
success is an orbit (gait.period_strides) also gets each seed's period and stride CV.
"""

from __future__ import annotations

import json
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from ciddp.controller.sweep.report import wilson
from ciddp.controller.sweep.table import RunTable


def g(x: float | None) -> str:
    """Three significant digits, never an exponent."""
    if x is None or not np.isfinite(x):
        return "-"
    if x == 0:
        return "0"
    digits = max(0, 2 - int(np.floor(np.log10(abs(x)))))
    return f"{x:.{digits}f}"


def _median(values) -> float | None:
    values = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return float(np.median(values)) if values else None


def _interval(passed: int, runs: int) -> str:
    """The Wilson 95 % interval of passed / runs, in percent."""
    low, high = wilson(passed, runs) or (math.nan, math.nan)
    return f"{100 * low:.0f}-{100 * high:.0f} %"


def table(directory: Path) -> str:
    meta = json.loads((directory / "sweep.json").read_text())
    # a sweep without axes (seeds only) is one row
    axis = meta["axes"][0] if meta["axes"] else {"name": "all", "keys": [], "values": [[]]}
    keys = axis["keys"]
    rows = [row for _, row in RunTable(directory / "runs.csv").numbered_rows()]
    lines = [f"`{meta['name']}` ({len(rows)} runs of {meta['scenario']}):", "",
             f"| {axis['name']} | runs | criteria met (Wilson 95 %) | failed updates (of all) | max per run | runs with any "
             f"| plan cost (median) | failed start-ups | start-up cost (median) | tracking RMS, first 1 s | pattern |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    orbit = any("gait.period_strides" in c for c in meta["success"])
    for value in axis["values"]:
        value = value if isinstance(value, list) else [value]
        mine = [r for r in rows if [r.get(k) for k in keys] == value]
        failed = [r.get("failed_updates") or 0 for r in mine]
        updates = sum(r.get("updates") or 0 for r in mine)
        passed = sum(r.get("success") is True for r in mine)
        patterns = Counter(r.get("gait.pattern") or "-" for r in mine).most_common()
        label = value[0] if len(value) == 1 else tuple(value) if value else "all"
        lines.append(
            f"| {label} | {len(mine)} | {passed} ({_interval(passed, len(mine))}) | "
            f"{sum(failed)} of {updates} ({100 * sum(failed) / max(updates, 1):.2f} %) | {max(failed, default=0)} | "
            f"{sum(f > 0 for f in failed)} | {g(_median(r.get('plan_cost.median') for r in mine))} | "
            f"{sum(r.get('startup_failed') is True for r in mine)} | "
            f"{g(_median(r.get('startup_cost') for r in mine))} | "
            f"{g(_median(r.get('tracking_rms_first_1s') for r in mine))} | "
            + ", ".join(f"{p} {n}" for p, n in patterns) + " |")
    if orbit:   # the periodicity study: each seed's period and stride CV
        lines += ["", "| seed | period (flights) | stride CV | flights | flights < 50 ms, second half |",
                  "|---:|---:|---:|---:|---:|"]
        for r in sorted(rows, key=lambda r: r["seed"]):
            flights = json.loads(r.get("flights.json") or "[]")
            half = (r.get("duration_s") or 0) / 2
            short = sum(f["duration_s"] < 0.05 for f in flights if f["start_s"] >= half)
            cv = r.get("gait.stride_cv")
            lines.append(f"| {r['seed']} | {r.get('gait.period_strides') or 'none'} | "
                         f"{'-' if cv is None else f'{100 * cv:.1f} %'} | {r.get('hops')} | {short} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print("\n\n".join(table(Path(d)) for d in sys.argv[1:]))
