"""`ciddp sweep SWEEP.toml | report DIR | bench`: the command line of the sweep (controller.sweep.run),
its report (controller.sweep.report) and its throughput bench (controller.bench), apart from
all three so that none of them imports its caller."""

from __future__ import annotations

import json
from pathlib import Path

from ciddp.controller.outputs import check_distinct
from ciddp.controller.sweep import report as sweep_report
from ciddp.controller.sweep.errors import SweepError
from ciddp.controller.sweep.ray import LOCAL_RAY
from ciddp.controller.sweep.run import run_sweep


def add_sweep_parser(commands) -> None:
    """Register `ciddp sweep` on the CLI's subcommands."""
    p = commands.add_parser(
        "sweep", help="run a study (a sweep file) on local cores or Ray; report one; benchmark",
        description="ciddp sweep SWEEP.toml: run every run of a sweep file into DIR/runs.csv. "
                    "ciddp sweep report DIR: success rates, heat maps, worst cases. "
                    "ciddp sweep bench: throughput of the local pool.")
    p.add_argument("target", metavar="SWEEP.toml|report|bench")
    p.add_argument("directory", nargs="?", metavar="DIR", help="report: the sweep's output directory")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: all cores; "
                                                             "1: serially in this process)")
    p.add_argument("--ray", nargs="?", const=LOCAL_RAY, metavar="ADDRESS",
                   help="run as Ray tasks: on the cluster at ADDRESS, or without one on a local Ray "
                        "started for the command (put --ray after the sweep file)")
    p.add_argument("--out", metavar="DIR", help="the output directory (default runs/out/sweeps/<name>-<UTC>)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out DIR: skip its finished runs")
    p.add_argument("--seeds", type=int, metavar="N", help="seeds 0..N-1 instead of the file's seeds")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures (success per axis, heat maps) into DIR")
    p.add_argument("--heatmap", metavar="AXIS,AXIS", help="the two axes of the printed heat map "
                                                          "(default: the first two)")
    p.add_argument("--key", metavar="COLUMN", help="report: map the most common value of this runs.csv column "
                                                   "(e.g. gait.pattern) over the heat map's two axes")
    p.add_argument("--runs", type=int, metavar="N", help="bench: runs in the sweep (default 100)")
    p.set_defaults(handler=cmd_sweep)


def _forbid(args, names: tuple[str, ...], what: str) -> None:
    for name in names:
        value = getattr(args, name)
        if value not in (None, False):
            raise SweepError(f"--{name}: not an option of {what}")


def cmd_sweep(args) -> int:
    if args.target == "report":
        if args.directory is None:
            raise SweepError("sweep report: which directory? (ciddp sweep report DIR)")
        _forbid(args, ("workers", "ray", "out", "resume", "seeds", "runs"), "sweep report")
        return sweep_report.report_main(Path(args.directory), plots=args.plots, as_json=args.json,
                                        heatmap=args.heatmap, key=args.key)
    if args.target == "bench":
        _forbid(args, ("ray", "out", "resume", "seeds", "json", "plots", "heatmap", "key"), "sweep bench")
        if args.directory is not None:
            raise SweepError(f"sweep bench: unexpected argument {args.directory!r}")
        workers, runs = args.workers or 2, args.runs or 100
        _at_least_one(workers, "--workers")
        _at_least_one(runs, "--runs")
        from ciddp.controller.bench import bench_throughput
        print(json.dumps(bench_throughput(runs=runs, workers=workers), indent=2))
        return 0
    if args.directory is not None:
        raise SweepError(f"sweep: unexpected argument {args.directory!r} (report takes DIR: ciddp sweep report DIR)")
    _forbid(args, ("runs",), "sweep")
    if args.workers is not None:
        _at_least_one(args.workers, "--workers")
    if args.seeds is not None:
        _at_least_one(args.seeds, "--seeds")
    if args.ray is not None and args.ray.endswith(".toml"):
        raise SweepError(f"--ray took {args.ray!r} as its ADDRESS: put --ray after the sweep file")
    if args.plots is not None:
        _claim_plots_directory(Path(args.plots), args.out, args.resume)
    result = run_sweep(args.target, out=args.out, workers=args.workers, ray=args.ray, resume=args.resume,
                       seeds=args.seeds)
    if result.interrupted and result.ran + result.skipped == 0:
        return 130   # stopped before any run finished: nothing to report
    code = sweep_report.report_main(result.directory, plots=args.plots, as_json=args.json, heatmap=args.heatmap,
                                    key=args.key,
                                    extra={"ran": result.ran, "skipped": result.skipped,
                                           "wall_s": result.wall_s}, plots_claimed=True)
    return 130 if result.interrupted else code


def _claim_plots_directory(plots: Path, out: str | None, resume: bool) -> None:
    """--plots DIR, made before the sweep's first run, apart from --out DIR."""
    if out is not None:
        check_distinct([("--out", out), ("--plots", plots)])
        if not resume and plots.resolve().is_relative_to(Path(out).resolve()):
            raise SweepError(f"--plots {plots}: inside --out {out}, which must be new or empty; put the plots "
                             f"elsewhere, or make them after with ciddp sweep report {out} --plots {plots}")
    sweep_report.claim_plots_directory(plots)


def _at_least_one(value: int, flag: str) -> None:
    if value < 1:
        raise SweepError(f"{flag} {value}: must be >= 1")
