"""docs/speed.md's tables, written from one `ciddp bench` JSON object (never by hand).

    ciddp bench > bench.json                                  # the JSON, on stdout
    python docs/speed_tables.py bench.json                    # print the tables as Markdown
    python docs/speed_tables.py bench.json --write docs/speed.md   # replace them between the markers

``--write`` replaces what lies between ``<!-- bench:begin -->`` and ``<!-- bench:end -->`` in the
file and leaves the rest of the page alone. Every figure is the JSON's (medians unless named p95),
rounded to three significant digits; the machine (CPU, cores, compiler, load) is named from the
JSON's ``machine``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
ROBOTS = (("hopper", "hopper"), ("cartpole", "cart-pole"), ("quadruped", "quadruped"), ("hopper3d", "3-D hopper"),
          ("go2", "go2"))
# The finite-difference baselines: (key in the JSON's baselines, what the horizon is of).
FD_BASELINES = (("fd_linearize_3d", "the 3-D hopper"), ("fd_linearize_go2", "go2"))

# The targets the project set itself: (what, test on the bench JSON, what this run has).
TARGET_SWINGUP_SPEEDUP, TARGET_SWINGUP_COST = 20.0, 1.001
TARGET_LOGGING_RATIO = 0.85
TARGET_HOPPER_ITERATION_MS, TARGET_HOPPER_UPDATE_MS, TARGET_HOPPER_RTF = 0.06, 0.13, 20.0
# Issue 25's for go2: at least 40 Hz with an update's p95 below its period, the loop at 0.5x real
# time or better, the first compile within 5 minutes, a start from the cache within 5 s.
TARGET_GO2_RATE_HZ, TARGET_GO2_RTF, TARGET_GO2_COMPILE_S, TARGET_GO2_CACHED_S = 40.0, 0.5, 300.0, 5.0


def g(x: float | None, digits: int = 3) -> str:
    """Three significant digits, never an exponent (0.00891, 0.161, 1.17, 173; 160 for 161 to two)."""
    if x is None:
        return "-"
    if x == 0:
        return "0"
    text = f"{x:.{digits}g}"
    if "e" in text and abs(x) >= 1:  # 161 to two digits: 160, never 1.6e+02
        text = f"{round(x, digits - 1 - math.floor(math.log10(abs(x)))):.0f}"
    elif "e" in text:
        text = f"{x:.{max(digits, 1)}f}"
    return text


def pct(fraction: float | None) -> str:
    return "-" if fraction is None else f"{g(100 * fraction)} %"


def faster(ratio: float) -> str:
    """How many times faster ciddp's figure is than the other way's (their time over ours), or slower."""
    return f"{g(ratio)}x faster" if ratio >= 1 else f"{g(1 / ratio)}x slower"


def machine_line(bench: dict) -> str:
    m = bench.get("machine", {})
    load = m.get("load_average_1min", {})
    parts = [f"**{m.get('cpu', 'unknown CPU')}**, {m.get('cores', '?')} cores"]
    if m.get("started_utc"):
        parts.append(f"started {m['started_utc']}")
    parts.append(f"Python {m.get('python', '?')}, casadi {m.get('casadi', '?')}, numpy {m.get('numpy', '?')}")
    parts.append(f"compiler {m.get('compiler') or 'none (interpreted)'}")
    if load:
        parts.append(f"1-minute load average {g(load.get('start'))} at the start, {g(load.get('end'))} at the end")
    quick = " (`--quick`: fewer repetitions)" if bench.get("quick") else ""
    return "One `ciddp bench` run" + quick + ": " + "; ".join(parts) + ". Medians unless marked p95."


def planner_table(bench: dict) -> str:
    robots = [(key, label) for key, label in ROBOTS if key in bench]
    loops = {entry["scenario"]: entry for entry in bench.get("closed_loops", {}).values()}
    header = "| | " + " | ".join(f"{label}, N = {bench[key]['N']}" for key, label in robots) + " |"
    rows = [header, "|---" * (len(robots) + 1) + "|"]

    def row(title, cell):
        cells = []
        for key, _ in robots:
            try:
                cells.append(cell(bench[key]))
            except (KeyError, TypeError):
                cells.append("")
        if any(cells):
            rows.append(f"| {title} | " + " | ".join(cells) + " |")

    def iteration(e):
        return f"{g(e['iteration_ms']['median'])} ms (p95 {g(e['iteration_ms']['p95'])})"

    def parts(e):
        return f"{g(e['linearize_ms'])} / {g(e['backward_ms'])} / {g(e['line_search_ms'])} ms"

    def boxqp(e):
        m = e["in_mpc"]
        if "boxqp_variants" not in m:
            return f"({e['nu']} controls: projected Newton)" if e["nu"] > 2 else ""
        v = m["boxqp_variants"]
        return (f"iteration {g(v['projected_newton']['iteration_ms']['median'])} ms, backward pass "
                f"{g(v['projected_newton']['backward_ms'])} ms: the enumeration is "
                f"{g(v['iteration_speedup'])}x / {g(v['backward_speedup'])}x faster")

    def update(e):
        u = e["in_mpc"]["update"]
        return (f"{g(u['solve_ms'])} ms = {g(u['load_ms'])} + {g(u['iterations_ms'])} + {g(u['rest_ms'])}; "
                f"{g(u['plan_ms'])} ms")

    def loop(e):
        return loops[e["scenario"]]

    row("one DDP iteration, start-up problem", iteration)
    row("linearise / backward pass / line search", parts)
    row("full step (alpha = 1) accepted, start-up problem", lambda e: pct(e["alpha_one_fraction"]))
    row("one DDP iteration, MPC updates (`in_mpc`)", lambda e: iteration(e["in_mpc"]))
    row("linearise / backward pass / line search, MPC updates", lambda e: parts(e["in_mpc"]))
    row("full step (alpha = 1) accepted, MPC updates", lambda e: pct(e["in_mpc"]["alpha_one_fraction"]))
    row("the same with the box QP by projected Newton (`boxqp_variants`)", boxqp)
    row("an update's solve replayed back to back (`in_mpc.update`): load + iterations + rest; "
        "then the plan's policy terms", update)
    row("the same solves split at the compiled calls: inside them / around them "
        "(`compiled_ms` / `around_compiled_ms`)",
        lambda e: f"{g(e['in_mpc']['update']['compiled_ms'])} / {g(e['in_mpc']['update']['around_compiled_ms'])} ms")
    row("the same updates in the closed loop that recorded them, just before (`loop_update_ms`)",
        lambda e: f"{g(e['in_mpc']['update']['loop_update_ms'])} ms, "
                  f"{g(e['in_mpc']['update']['loop_over_replay'])}x the replay")
    row("`solve(max_iter=2)` on the start-up problem", lambda e: f"{g(e['solve_2iter_ms'])} ms")
    row("compile (empty cache) / start with the cache",
        lambda e: f"{g(e['compile_s'], 2)} s / {g(e['cached_start_s'], 2)} s" if e.get("compiled") else "interpreted")
    row("closed loop, no log: MPC update median / p95 (period)",
        lambda e: f"{g(loop(e)['mpc_update_ms']['median'])} / {g(loop(e)['mpc_update_ms']['p95'])} ms "
                  f"({g(loop(e)['mpc_period_ms'])} ms)")
    row("closed loop, no log: real-time factor", lambda e: f"{g(loop(e)['closed_loop_rtf'])}x")
    row("the same with the plant's Python step",
        lambda e: f"{g(loop(e)['python_plant_step']['closed_loop_rtf'])}x "
                  f"(the C step {g(loop(e)['c_plant_step_speedup'])}x as fast)")

    def per_step(e):
        p = loop(e)["per_plant_step"]
        readings = p["state_us"] + p["contact_us"] + p["reference_us"]
        return f"{g(p['plant_step_us'])} / {g(p['policy_us'])} / {g(readings)} / {g(p['rest_us'])} us"

    row("per plant step between updates (`per_plant_step`, means): plant step / policy / "
        "state + contact + reference / the rest", per_step)
    return "\n".join(rows)


def baselines_table(bench: dict) -> str:
    b = bench.get("baselines", {})
    rows = ["| baseline | ciddp | the other way | ratio |", "|---|---|---|---|"]
    if "fd_linearize" in b:
        f = b["fd_linearize"]
        rows.append(f"| linearising {f['N']} hopper steps | hot path {g(f['hot_ms'])} ms | MuJoCo finite "
                    f"differences (`mjd_transitionFD` on the MJCF at {g(1000 * f['dt'])} ms) {g(f['fd_ms'])} ms | "
                    f"{faster(f['ratio'])} (the public `Model.linearize`: {g(f['model_linearize_ms'])} ms) |")
    for key, label in FD_BASELINES:
        if key in b:
            f = b[key]
            rows.append(f"| linearising {f['N']} steps of {label} (`{f['scenario']}`) | hot path {g(f['hot_ms'])} ms | "
                        f"MuJoCo finite differences at {g(1000 * f['dt'])} ms: {g(f['fd_ms'])} ms | {faster(f['ratio'])} "
                        f"(the public `Model.linearize`: {g(f['model_linearize_ms'])} ms) |")
    if "ipopt_swingup" in b:
        s = b["ipopt_swingup"]
        rows.append(f"| cart-pole swing-up OCP (`runs/{s['scenario']}.toml`, N = {s['N']}) | DDP, `value_gradient = "
                    f"\"{s['ddp_value_gradient']}\"`: {s['ddp_iterations']} iterations, {g(s['ddp_ms'])} ms, cost "
                    f"{s['ddp_cost']:.2f} | IPOPT (multiple shooting, same model and cost): {g(s['ipopt_ms'])} ms, "
                    f"cost {s['ipopt_cost']:.2f} | {g(s['speedup'])}x faster; IPOPT started at DDP's answer ends at "
                    f"{s['ipopt_at_ddp_cost']:.2f} |")
        if "ddp_model_gradient" in s:
            d = s["ddp_model_gradient"]
            rows.append(f"| the same, default `value_gradient = \"model\"` | {d['ddp_iterations']} iterations, "
                        f"{g(d['ddp_ms'])} ms, cost {d['ddp_cost']:.2f} | | {g(d['speedup'])}x faster, cost "
                        f"{d['cost_ratio']:.4f}x |")
    if "logging" in b:
        lg = b["logging"]
        rows.append(f"| logging and progress (`ciddp run` against the bare loop, hop in place) | "
                    f"{g(lg['rtf_logged'])}x real time logged | {g(lg['rtf_unlogged'])}x bare | "
                    f"{lg['ratio']:.2f} (cpu-time ratio {lg['cpu_ratio']:.2f}) |")
    return "\n".join(rows)


def targets_table(bench: dict) -> str:
    rows = ["| target | this run | |", "|---|---|---|"]

    def add(what, value, met):
        rows.append(f"| {what} | {value} | {'met' if met else 'not met'} |")

    b = bench.get("baselines", {})
    if "ipopt_swingup" in b:
        s = b["ipopt_swingup"]
        add(f"swing-up: DDP >= {g(TARGET_SWINGUP_SPEEDUP)}x faster than IPOPT, cost within 0.1 %",
            f"{g(s['speedup'])}x, cost ratio {s['cost_ratio']:.3f}",
            s["speedup"] >= TARGET_SWINGUP_SPEEDUP and s["cost_ratio"] <= TARGET_SWINGUP_COST)
    if "logging" in b:
        r = b["logging"]["ratio"]
        add(f"logging and progress cost <= 15 %: ratio >= {TARGET_LOGGING_RATIO}", f"{r:.2f}", r >= TARGET_LOGGING_RATIO)
    hopper = bench.get("hopper")
    loop = bench.get("closed_loops", {}).get("hop_in_place")
    if hopper and "in_mpc" in hopper:
        it = hopper["in_mpc"]["iteration_ms"]["median"]
        add(f"hopper: one DDP iteration <= {TARGET_HOPPER_ITERATION_MS} ms",
            f"{g(it)} ms in the MPC loop, {g(hopper['iteration_ms']['median'])} ms on the start-up problem",
            it <= TARGET_HOPPER_ITERATION_MS)
    if hopper and loop and "in_mpc" in hopper:
        u = loop["mpc_update_ms"]["median"]
        upd = hopper["in_mpc"]["update"]
        add(f"hopper: MPC update <= {TARGET_HOPPER_UPDATE_MS} ms",
            f"{g(u)} ms in the closed loop; its solve and plan replayed back to back "
            f"{g(upd['solve_ms'] + upd['plan_ms'])} ms", u <= TARGET_HOPPER_UPDATE_MS)
    if loop:
        add(f"hopper: bare closed loop >= {g(TARGET_HOPPER_RTF)}x real time", f"{g(loop['closed_loop_rtf'])}x",
            loop["closed_loop_rtf"] >= TARGET_HOPPER_RTF)
    rows += go2_targets(bench)
    return "\n".join(rows)


def go2_targets(bench: dict) -> list[str]:
    rows = []

    def add(what, value, met):
        rows.append(f"| {what} | {value} | {'met' if met else 'not met'} |")

    go2 = bench.get("go2")
    loop = next((e for e in bench.get("closed_loops", {}).values() if e["scenario"] == (go2 or {}).get("scenario")), None)
    if loop:
        rate, p95 = 1e3 / loop["mpc_period_ms"], loop["mpc_update_ms"]["p95"]
        add(f"go2: MPC at >= {g(TARGET_GO2_RATE_HZ)} Hz, an update's p95 below its period",
            f"{g(rate)} Hz, p95 {g(p95, 4)} ms against {g(loop['mpc_period_ms'])} ms",
            rate >= TARGET_GO2_RATE_HZ and p95 < loop["mpc_period_ms"])
        add(f"go2: closed loop >= {g(TARGET_GO2_RTF)}x real time", f"{g(loop['closed_loop_rtf'])}x",
            loop["closed_loop_rtf"] >= TARGET_GO2_RTF)
    if go2 and go2.get("compiled"):
        add(f"go2: first compile <= {g(TARGET_GO2_COMPILE_S)} s", f"{g(go2['compile_s'])} s",
            go2["compile_s"] <= TARGET_GO2_COMPILE_S)
        add(f"go2: start from the cache < {g(TARGET_GO2_CACHED_S)} s", f"{g(go2['cached_start_s'])} s",
            go2["cached_start_s"] < TARGET_GO2_CACHED_S)
    return rows


def markdown(bench: dict) -> str:
    return "\n\n".join([machine_line(bench), planner_table(bench), "Baselines, same run:", baselines_table(bench),
                        "The targets the project set itself, against this run:", targets_table(bench)]) + "\n"


def replace_between_markers(page: str, tables: str) -> str:
    start, end = page.find(BEGIN), page.find(END)
    if start < 0 or end < start:
        raise ValueError(f"the page has no {BEGIN} ... {END} pair")
    return page[:start + len(BEGIN)] + "\n" + tables + page[end:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bench_json", metavar="BENCH.json", help="what `ciddp bench` printed ('-': stdin)")
    parser.add_argument("--write", metavar="PAGE.md", help="replace the tables between the markers in this page")
    args = parser.parse_args(argv)
    text = sys.stdin.read() if args.bench_json == "-" else Path(args.bench_json).read_text()
    tables = markdown(json.loads(text))
    if args.write:
        page = Path(args.write)
        page.write_text(replace_between_markers(page.read_text(), tables))
    else:
        sys.stdout.write(tables)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
