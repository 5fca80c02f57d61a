"""``ciddp sweep report DIR``: what a sweep's table says.

- the success rate per axis value (random axes in 5 bins: equal widths, or equal
  ratios for a log-uniform axis) with its Wilson 95 % interval;
- a heat map of the success rate over two axes (text: the first two axes or
  --heatmap A,B, either of which may be the seed; JSON and --plots: every pair
  of axes, and the seed when there is only one axis);
- with --key COLUMN, a categorical heat map over those two axes instead of the
  printed rate: the most common value of a runs.csv column per cell (e.g.
  gait.pattern), with a legend (text, JSON and --plots);
- the worst runs, each with the ``ciddp run`` command that reruns it alone:
  errors and time-outs first, then the runs failing the most conditions, then
  those furthest from passing their first failed condition.

A run that raised or timed out counts as a failure in every rate.

What it cannot read is one line (SweepError), never a report: a sweep.json of
another version or shape, a runs.csv that is missing, empty or has only its
header (no run has finished yet), columns that are not sweep.json's axes, or a
cell that is not what the sweep writes there (a run, seed or success that is
not one, an axis value that is none of the axis's). The one exception is a
last row cut short (the sweep was stopped, or is still writing it): it is not
counted, and the report says so.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ciddp.controller.outputs import OutputError, claim, claim_directory, strict_json
from ciddp.controller.sweep.errors import SweepError
from ciddp.controller.sweep.meta import META_NAME, read_meta, scenario_for_here
from ciddp.controller.sweep.plan import rerun_command
from ciddp.controller.sweep.table import TABLE_NAME, RunTable, format_cell

Z_95 = 1.959963984540054          # the standard normal's 97.5 % quantile
BINS = 5
MAX_INTEGER_VALUES = 8            # an integer axis with more values than this is binned
WORST_SHOWN = 5


def wilson(passed: int, runs: int, z: float = Z_95) -> tuple[float, float] | None:
    """Wilson score interval of a success rate passed / runs (None without runs)."""
    if runs == 0:
        return None
    p, n = passed / runs, runs
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # The interval holds p exactly; rounding can put a bound a hair inside it at p = 0 or 1.
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


@dataclass
class Group:
    label: str
    runs: int = 0
    passed: int = 0

    def as_dict(self) -> dict:
        interval = wilson(self.passed, self.runs)
        return {"value": self.label, "runs": self.runs, "passed": self.passed,
                "rate": self.passed / self.runs if self.runs else None,
                "wilson95": list(interval) if interval else None}


@dataclass
class ReportAxis:
    """An axis as the report groups it: ordered labels and the label of a row."""

    name: str
    keys: list
    labels: list[str]
    label_of: Callable[[dict], str | None] = field(repr=False)


def _number_label(v: float) -> str:
    return f"{v:.3g}"


def _bins(axis: dict) -> ReportAxis:
    low, high, key = axis["low"], axis["high"], axis["keys"][0]
    if axis["kind"] == "integers" and high - low + 1 <= MAX_INTEGER_VALUES:
        labels = [str(v) for v in range(int(low), int(high) + 1)]
        return ReportAxis(axis["name"], axis["keys"], labels,
                          lambda row: str(row[key]) if _is_integer(row.get(key)) else None)
    if axis["kind"] == "integers":
        edges = np.floor(np.linspace(low, high + 1, BINS + 1)).astype(int)
        labels = [f"{a}-{b - 1}" for a, b in zip(edges[:-1], edges[1:])]
    else:
        space = np.geomspace if axis["kind"] == "log_uniform" else np.linspace
        edges = space(low, high, BINS + 1)
        labels = [f"[{_number_label(a)}, {_number_label(b)}{']' if i == BINS - 1 else ')'}"
                  for i, (a, b) in enumerate(zip(edges[:-1], edges[1:]))]

    def label_of(row):
        v = row.get(key)
        if not _is_number(v) or (axis["kind"] == "integers" and not (_is_integer(v) and low <= v <= high)):
            return None
        # a continuous draw rounded to 4 digits may fall just outside the range: it joins the end bin
        i = int(np.searchsorted(edges, v, side="right")) - 1
        return labels[min(max(i, 0), BINS - 1)]
    return ReportAxis(axis["name"], axis["keys"], labels, label_of)


def _is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _cells(values) -> tuple[str, ...]:
    return tuple(format_cell(v) for v in values)


def _show_point(cells: tuple[str, ...]) -> str:
    return cells[0] if len(cells) == 1 else "(" + ", ".join(cells) + ")"


def report_axes(meta: dict, rows: list[dict]) -> list[ReportAxis]:
    """The sweep's axes, then the seed (every seed in the table)."""
    result = []
    for axis in meta["axes"]:
        if axis["kind"] in ("values", "choice"):
            keys = axis["keys"]
            labels = list(dict.fromkeys(_show_point(_cells(v)) for v in axis["values"]))
            result.append(ReportAxis(axis["name"], keys, labels,
                                     lambda row, keys=keys: _show_point(_cells(row.get(k) for k in keys))))
        else:
            result.append(_bins(axis))
    seeds = sorted({row["seed"] for row in rows if row.get("seed") is not None})
    result.append(ReportAxis("seed", ["seed"], [str(s) for s in seeds], lambda row: str(row.get("seed"))))
    return result


def groups(axis: ReportAxis, rows: list[dict]) -> list[Group]:
    by_label = {label: Group(label) for label in axis.labels}
    for row in rows:
        group = by_label.get(axis.label_of(row))
        if group is not None:
            group.runs += 1
            group.passed += row.get("success") is True
    return list(by_label.values())


def heatmap(x: ReportAxis, y: ReportAxis, rows: list[dict]) -> dict:
    """Runs and passes per (y value, x value): rows of y, columns of x."""
    runs = np.zeros((len(y.labels), len(x.labels)), dtype=int)
    passed = np.zeros_like(runs)
    xi, yi = {l: i for i, l in enumerate(x.labels)}, {l: i for i, l in enumerate(y.labels)}
    for row in rows:
        i, j = yi.get(y.label_of(row)), xi.get(x.label_of(row))
        if i is not None and j is not None:
            runs[i, j] += 1
            passed[i, j] += row.get("success") is True
    rate = [[passed[i, j] / runs[i, j] if runs[i, j] else None for j in range(len(x.labels))]
            for i in range(len(y.labels))]
    return {"x": x.name, "y": y.name, "x_values": x.labels, "y_values": y.labels,
            "runs": runs.tolist(), "passed": passed.tolist(), "rate": rate}


MISSING = "-"   # a categorical map's cell value for a run without one (an error, a null)


def categorical_heatmap(x: ReportAxis, y: ReportAxis, rows: list[dict], key: str) -> dict:
    """The most common value of column `key` per (y value, x value), its count and the cell's runs.

    A tie goes to the value first in the legend's order (most cells overall, then alphabetical),
    so the map does not depend on the order the runs finished in. legend: every value, with the
    number of runs that had it."""
    xi, yi = {l: i for i, l in enumerate(x.labels)}, {l: i for i, l in enumerate(y.labels)}
    cells = [[[] for _ in x.labels] for _ in y.labels]
    for row in rows:
        i, j = yi.get(y.label_of(row)), xi.get(x.label_of(row))
        if i is not None and j is not None:
            value = row.get(key)
            cells[i][j].append(MISSING if value is None else format_cell(value))
    totals = {}
    for value in (v for line in cells for cell in line for v in cell):
        totals[value] = totals.get(value, 0) + 1
    order = sorted(totals, key=lambda v: (-totals[v], v))
    rank = {v: r for r, v in enumerate(order)}
    mode = [[min(cell, key=lambda v: (-cell.count(v), rank[v])) if cell else None for cell in line] for line in cells]
    return {"x": x.name, "y": y.name, "key": key, "x_values": x.labels, "y_values": y.labels,
            "mode": mode, "mode_runs": [[cell.count(m) if m else 0 for cell, m in zip(line, ms)]
                                        for line, ms in zip(cells, mode)],
            "runs": [[len(cell) for cell in line] for line in cells],
            "legend": [{"value": v, "runs": totals[v]} for v in order]}


def _worst_key(row: dict):
    margin = row.get("margin")
    furthest = margin if isinstance(margin, (int, float)) and not math.isnan(margin) else math.inf
    return (0 if row.get("error") else 1, -(row.get("conditions_failed") or 0), furthest, row.get("run", 0))


def worst_cases(meta: dict, rows: list[dict], varied_keys: list[str], n: int = WORST_SHOWN) -> list[dict]:
    failed = sorted((r for r in rows if r.get("success") is not True), key=_worst_key)
    result = []
    for row in failed[:n]:
        overrides = json.loads(row.get("overrides") or "[]")
        result.append({"run": row.get("run"), "seed": row.get("seed"),
                       "varied": {k: row.get(k) for k in varied_keys},
                       "failed": row.get("failed"), "error": row.get("error"), "log": row.get("log"),
                       "command": rerun_command(scenario_for_here(meta["scenario"]), row.get("seed"), overrides)})
    return result


def _heatmap_pairs(axes: list[ReportAxis]) -> list[tuple[ReportAxis, ReportAxis]]:
    """Every pair of sweep axes; the seed joins in when there are fewer than two of them."""
    sweep_axes, seed = axes[:-1], axes[-1]
    candidates = sweep_axes if len(sweep_axes) >= 2 else sweep_axes + ([seed] if len(seed.labels) > 1 else [])
    return list(itertools.combinations(candidates, 2))


def _find_axis(axes: list[ReportAxis], name: str) -> ReportAxis | None:
    return next((a for a in axes if name.strip() in (a.name, *a.keys)), None)


def _two_axes(axes: list[ReportAxis], text: str) -> tuple[ReportAxis, ReportAxis]:
    """'A,B' -> the axes A and B, by name or key (a name may itself hold a comma)."""
    parts = text.split(",")
    for i in range(1, len(parts)):
        first, second = _find_axis(axes, ",".join(parts[:i])), _find_axis(axes, ",".join(parts[i:]))
        if first and second:
            if first is second:
                raise SweepError(f"--heatmap {text}: the same axis twice; expected two different axes")
            return first, second
    if len(parts) == 1 and _find_axis(axes, text) is not None:
        raise SweepError(f"--heatmap {text}: one axis; expected two, AXIS,AXIS "
                         f"(axes: {'; '.join(a.name for a in axes)})")
    unknown = next((p for p in parts if _find_axis(axes, p) is None), text)
    raise SweepError(f"--heatmap {unknown.strip()}: no such axis; expected AXIS,AXIS "
                     f"(axes: {'; '.join(a.name for a in axes)})")


def recorded_rows(table: RunTable, meta: dict) -> list[tuple[int, dict]]:
    """(line, row) of the table's complete rows; SweepError when there is none, or when its columns
    are not the axes of sweep.json."""
    if not table.path.exists():
        raise SweepError(f"{table.path}: no such file: no run of this sweep has finished yet")
    numbered = table.numbered_rows()
    if not table.columns:
        raise SweepError(f"{table.path}: empty (not even a header): no run of this sweep has finished yet")
    missing = next((k for a in meta["axes"] for k in a["keys"] if k not in table.columns), None)
    if missing is not None:
        raise SweepError(f"{table.path}: line 1: no column {missing!r}, which {META_NAME} varies: "
                         f"the table and {META_NAME} are not of one sweep")
    if not numbered:
        cut = f" (line {table.incomplete_line} is incomplete)" if table.incomplete_line else ""
        raise SweepError(f"{table.path}: a header and no row{cut}: no run of this sweep has finished yet")
    return numbered


def check_axis_cells(table: Path, axes: list[ReportAxis], numbered: list[tuple[int, dict]]) -> None:
    """SweepError naming the line and the column of a row whose value is none of its axis's values
    (a grid axis) or not a finite number (a random one): it would be counted nowhere, or in a wrong bin."""
    for line, row in numbered:
        for axis in axes:
            if axis.label_of(row) not in axis.labels:
                shown = _show_point(_cells(row.get(k) for k in axis.keys))
                raise SweepError(f"{table}: line {line}: column {', '.join(map(repr, axis.keys))}: "
                                 f"{shown or 'empty'} is not a value of the axis {axis.name!r} of {META_NAME}")


def build_report(directory: Path, heatmap_axes: str | None = None, key: str | None = None) -> dict:
    """The report of the sweep in `directory` as one JSON-able dict; key: a runs.csv column whose
    most common value per cell the shown heat map's axes also map (categorical_heatmap)."""
    meta = read_meta(directory)
    table = RunTable(directory / TABLE_NAME)
    numbered = recorded_rows(table, meta)
    rows = [row for _, row in numbered]
    axes = report_axes(meta, rows)
    check_axis_cells(table.path, axes[:-1], numbered)  # not the seed axis: its labels are the table's own seeds
    varied_keys = [k for a in meta["axes"] for k in a["keys"]]
    passed = sum(r.get("success") is True for r in rows)
    errors = sum(bool(r.get("error")) for r in rows)
    timeouts = sum(str(r.get("error") or "").startswith("time limit") for r in rows)
    pairs = _heatmap_pairs(axes)
    if heatmap_axes is not None:
        shown = _two_axes(axes, heatmap_axes)
    else:   # in text, the seed only when asked for: a row per seed is long
        shown = (axes[0], axes[1]) if len(axes) > 2 else None
    if key is not None:
        if key not in table.columns:
            raise SweepError(f"--key {key}: no such column in {table.path} (a summary figure, e.g. gait.pattern)")
        if shown is None:
            raise SweepError(f"--key {key}: needs two axes for its map; the sweep has one (add --heatmap AXIS,seed)")
    interval = wilson(passed, len(rows))
    conditions = [{"condition": text, "failed": sum(r.get(f"condition_{i}") is False for r in rows)}
                  for i, text in enumerate(meta["success"])]
    return {
        "sweep": meta["name"], "description": meta.get("description", ""), "directory": str(directory),
        "table": str(table.path), "incomplete_line": table.incomplete_line, "scenario": meta["scenario"],
        "success": meta["success"], "conditions": conditions,
        "runs": len(rows), "passed": passed, "errors": errors, "timeouts": timeouts,
        "rate": passed / len(rows) if rows else None, "wilson95": list(interval) if interval else None,
        "wall_clock_keys": meta.get("wall_clock_keys", []),
        "sessions": meta.get("sessions", []),
        "axes": [{"name": a.name, "keys": a.keys, "groups": [g.as_dict() for g in groups(a, rows)]} for a in axes],
        "heatmaps": [heatmap(x, y, rows) for x, y in pairs],
        "heatmap_shown": heatmap(*shown, rows) if shown else None,
        "categorical": categorical_heatmap(*shown, rows, key) if key is not None else None,
        "worst": worst_cases(meta, rows, varied_keys),
    }


# ----------------------------------------------------------------------------- text
def _percent(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _interval(w) -> str:
    return "-" if w is None else f"{100 * w[0]:.0f}-{100 * w[1]:.0f} %"


def _wall(seconds) -> str:
    if seconds is None:
        return "?"
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s:02d} s" if m else f"{s} s"


def format_report(report: dict) -> str:
    """The report as Markdown (tables read in a terminal and paste into a README)."""
    lines = [f"## {report['sweep']}: {report['runs']} runs of {report['scenario']}"]
    if report["description"]:
        lines.append(report["description"])
    lines.append("")
    lines.append("success: " + (" and ".join(f"`{c}`" for c in report["success"]) or "the run completes"))
    lines.append(f"passed {report['passed']} of {report['runs']} ({_percent(report['rate'])}, "
                 f"Wilson 95 % {_interval(report['wilson95'])}); {report['errors']} errors "
                 f"({report['timeouts']} time-outs)")
    if report["incomplete_line"] is not None:
        lines.append(f"not counted: line {report['incomplete_line']} of {report['table']}, incomplete (being "
                     f"written, or cut short when the sweep was stopped); --resume runs it again")
    if len(report["conditions"]) > 1:
        lines.append("failed: " + "; ".join(f"`{c['condition']}` in {c['failed']} runs" for c in report["conditions"]))
    for s in report["sessions"]:
        lines.append(f"wall time: {_wall(s.get('wall_s'))} for {s.get('runs')} runs, {s.get('backend')}, "
                     f"{s.get('workers')} workers{' (interrupted)' if s.get('interrupted') else ''}")
    shown_axes = report["axes"] if len(report["axes"]) == 1 or len(report["axes"][-1]["groups"]) <= 10 \
        else report["axes"][:-1]
    for axis in shown_axes:
        lines += ["", f"| {axis['name']} | runs | passed | rate | Wilson 95 % |", "|---|---:|---:|---:|---|"]
        for g in axis["groups"]:
            lines.append(f"| {g['value']} | {g['runs']} | {g['passed']} | {_percent(g['rate'])} | "
                         f"{_interval(g['wilson95'])} |")
    h = report["heatmap_shown"]
    if h:
        lines += ["", f"passed / runs, {h['y']} (rows) by {h['x']} (columns):", "",
                  f"| {h['y']} \\ {h['x']} | " + " | ".join(h["x_values"]) + " |",
                  "|---|" + "---:|" * len(h["x_values"])]
        for label, runs, passed in zip(h["y_values"], h["runs"], h["passed"]):
            lines.append(f"| {label} | " + " | ".join(f"{p}/{n}" if n else "-" for p, n in zip(passed, runs)) + " |")
    c = report.get("categorical")
    if c:
        lines += ["", f"the most common {c['key']} (runs with it / runs), {c['y']} (rows) by {c['x']} (columns):", "",
                  f"| {c['y']} \\ {c['x']} | " + " | ".join(c["x_values"]) + " |",
                  "|---|" + "---:|" * len(c["x_values"])]
        for label, modes, counts, runs in zip(c["y_values"], c["mode"], c["mode_runs"], c["runs"]):
            lines.append(f"| {label} | " + " | ".join(f"{m} {k}/{n}" if n else "-"
                                                       for m, k, n in zip(modes, counts, runs)) + " |")
        lines += ["", f"legend ({c['key']}, runs): " + ", ".join(f"{v['value']} {v['runs']}" for v in c["legend"])]
    lines += ["", "worst cases:" if report["worst"] else "no failed runs."]
    for w in report["worst"]:
        varied = ", ".join(f"{k}={format_cell(v)}" for k, v in w["varied"].items())
        why = w["error"] or w["failed"]
        lines.append(f"- run {w['run']}, seed {w['seed']}{', ' + varied if varied else ''}: {why}")
        lines.append(f"  `{w['command']}`")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- plots
def _file_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


def plot_names(report: dict) -> list[str]:
    names = [f"success_{_file_name(a['name'])}.png" for a in report["axes"]]
    names += [f"heatmap_{_file_name(h['y'])}__{_file_name(h['x'])}.png" for h in report["heatmaps"]]
    c = report.get("categorical")
    if c:
        names.append(f"map_{_file_name(c['key'])}__{_file_name(c['y'])}__{_file_name(c['x'])}.png")
    return names


def claim_plots_directory(directory: Path) -> None:
    """Make --plots DIR before any work; it must be new or empty: a sweep's figure names are known
    only at the end (each figure is then claimed in it, never written over a file)."""
    claim_directory(directory, "--plots")
    if any(directory.iterdir()):
        raise OutputError(f"--plots {directory}: already exists and is not empty; choose another directory "
                          f"(nothing is overwritten)")


def write_plots(report: dict, directory: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = iter(plot_names(report))
    written = []

    def save(fig):
        out = claim(directory / next(names), "--plots")
        try:
            with open(out, "wb") as f:
                fig.savefig(f, format="png", dpi=110)
        except OSError as e:
            out.unlink(missing_ok=True)
            raise OutputError(f"--plots {out}: cannot write: {e.strerror or e}") from None
        plt.close(fig)
        written.append(out)

    for axis in report["axes"]:
        g = axis["groups"]
        fig, ax = plt.subplots(figsize=(max(5, 0.6 * len(g) + 2), 3.5))
        x = np.arange(len(g))
        rate = np.array([np.nan if v["rate"] is None else v["rate"] for v in g])
        low = np.array([np.nan if v["wilson95"] is None else v["wilson95"][0] for v in g])
        high = np.array([np.nan if v["wilson95"] is None else v["wilson95"][1] for v in g])
        ax.errorbar(x, rate, yerr=[rate - low, high - rate], fmt="o", capsize=4)
        ax.set_xticks(x, [v["value"] for v in g], rotation=30 if len(g) > 4 else 0, ha="right" if len(g) > 4 else "center")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("success rate (Wilson 95 %)")
        ax.set_xlabel(axis["name"])
        ax.set_title(f"{report['sweep']}: success by {axis['name']}")
        fig.tight_layout()
        save(fig)
    for h in report["heatmaps"]:
        rate = np.array([[np.nan if v is None else v for v in row] for row in h["rate"]], dtype=float)
        fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(h["x_values"]) + 2), max(3.5, 0.5 * len(h["y_values"]) + 1.5)))
        image = ax.imshow(rate, vmin=0, vmax=1, cmap="RdYlGn", origin="lower", aspect="auto")
        _label_cells(ax, h, h["passed"])
        fig.colorbar(image, ax=ax, label="success rate")
        ax.set_title(f"{report['sweep']}: success rate")
        fig.tight_layout()
        save(fig)
    if report.get("categorical"):
        save(_categorical_figure(report["sweep"], report["categorical"], plt))
    return written


def _label_cells(ax, grid: dict, counted) -> None:
    """A heat map's axes and, in each cell with runs, `counted[i][j]`/runs (a grid dict of the report)."""
    runs = grid["runs"]
    for i, j in itertools.product(range(len(runs)), range(len(runs[0]) if runs else 0)):
        if runs[i][j]:
            ax.text(j, i, f"{counted[i][j]}/{runs[i][j]}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(grid["x_values"])), grid["x_values"], rotation=30, ha="right")
    ax.set_yticks(range(len(grid["y_values"])), grid["y_values"])
    ax.set_xlabel(grid["x"])
    ax.set_ylabel(grid["y"])


def _categorical_figure(sweep: str, c: dict, plt):
    """The categorical map: one colour per value (the legend's order), each cell's count written in it."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    values = [v["value"] for v in c["legend"]]
    colours = [plt.get_cmap("tab10")(i % 10) for i in range(len(values))]
    index = {v: i for i, v in enumerate(values)}
    grid = np.array([[np.nan if m is None else index[m] for m in line] for line in c["mode"]], dtype=float)
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(c["x_values"]) + 3.5), max(3.5, 0.5 * len(c["y_values"]) + 1.5)))
    ax.imshow(grid, cmap=ListedColormap(colours), vmin=-0.5, vmax=len(values) - 0.5, origin="lower", aspect="auto")
    _label_cells(ax, c, c["mode_runs"])
    ax.legend(handles=[Patch(color=colours[i], label=v) for i, v in enumerate(values)], title=c["key"],
              loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(f"{sweep}: the most common {c['key']}")
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------- command
def report_main(directory: Path, *, plots: str | None = None, as_json: bool = False, heatmap: str | None = None,
                extra: dict | None = None, plots_claimed: bool = False, key: str | None = None) -> int:
    """Print the report of the sweep in `directory` (Markdown, or JSON), and write its plots.
    plots_claimed: the caller made the plots directory with claim_plots_directory before its work."""
    report = build_report(directory, heatmap, key)
    if plots is not None and not plots_claimed:   # before anything is printed
        claim_plots_directory(Path(plots))
    if extra:
        report.update(extra)
    if as_json:
        print(strict_json(report), end="")
    else:
        print(format_report(report))
    if plots is not None:
        for written in write_plots(report, Path(plots)):
            print(f"wrote {written}", file=sys.stderr)
    return 0
