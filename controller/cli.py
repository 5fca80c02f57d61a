"""The `ciddp` command line: list | run | replay | bench | sweep | robots | check-robot.

Errors a user can cause (a bad scenario, a bad flag, a missing or existing
file, a bad log) print one line ``ciddp: error: ...`` to stderr and exit 2;
errors of the program stay loud (a traceback). An interrupted run prints the
summary of what ran and exits 130.

Every output a command writes (the log, --json; replay's --plots and --video)
is claimed before any work: created empty and exclusively, with any missing
directories, so a name that exists, two outputs naming the same file or a
place that cannot be written is one line before the run, and two runs started
in the same second both get a log (the default name takes the next free -1,
-2, ...).

The heavy parts (the experiment loop, rerun, the replay, the benchmarks) are
imported only by the command that needs them, so ``ciddp list`` is quick and
a part that is not installed breaks only its own command.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import sys
import time
import warnings
from datetime import datetime, timezone
from pathlib import Path

from ciddp.controller.outputs import (OutputError, check_distinct, claim, claim_next_free, release, safe_stem, strict_json,
                               write_json)
from ciddp.controller.progress import ProgressPrinter
from ciddp.controller.scenario import (ScenarioError, display_path, list_scenarios, load_scenario, read_files,
                                       scenario_to_dict)
from ciddp.controller.summary import format_summary, summarize

EXIT_RUN_FAILED = 1            # the run ran but did not finish: its plant diverged
EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130          # the shell's convention for SIGINT
DEFAULT_LOG_DIR = Path("runs") / "out"   # relative: under the directory ciddp runs in
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"  # rerun's own default

# Modules that define exceptions meaning "the user's input is bad". They are
# looked up only if already imported: a module never imported raised nothing.
USER_ERROR_CLASSES = (("ciddp.controller.log", "LogError"), ("ciddp.controller.plant", "PlantError"),
                      ("ciddp.controller.replay", "ReplayError"), ("ciddp.controller.render", "RenderError"),
                      ("ciddp.controller.experiment", "ExperimentError"), ("ciddp.planner.robots", "RobotError"),
                      ("ciddp.controller.check_robot", "CheckRobotError"))


class CliError(Exception):
    """A bad command line: one line for the user."""


def _user_error_types() -> tuple[type, ...]:
    found: list[type] = [CliError, ScenarioError, OutputError]
    for module_name, class_name in USER_ERROR_CLASSES:
        cls = getattr(sys.modules.get(module_name), class_name, None)
        if isinstance(cls, type) and issubclass(cls, Exception):
            found.append(cls)
    return tuple(found)


def _one_line(message: object) -> str:
    return " ".join(str(message).split()) or "(no message)"


# ----------------------------------------------------------------------------- files
def utc_stamp(now: datetime | None = None) -> str:
    return (now or datetime.now(timezone.utc)).strftime("%Y%m%dT%H%M%SZ")


def default_log_path(name: str, directory: Path = DEFAULT_LOG_DIR, stamp: str | None = None) -> Path:
    """Claim directory/<name>-<UTC stamp>.rrd, or the next free -1, -2, ...: created empty, atomically.

    `name` (a scenario's free-text name) is made a safe file name first: it
    cannot climb out of `directory` or be empty."""
    stem = f"{safe_stem(name)}-{stamp or utc_stamp()}"
    return claim_next_free(directory, stem, ".rrd", "log")


def _require_suffix(path: str, flag: str, suffixes: tuple[str, ...]) -> None:
    if Path(path).suffix.lower() not in suffixes:
        raise CliError(f"{flag} {path}: expected a {' or '.join(suffixes)} file")


# ----------------------------------------------------------------------------- commands
def cmd_list(args) -> int:
    scenarios = list_scenarios()
    width = max((len(name) for name, _ in scenarios), default=0)
    for name, description in scenarios:
        print(f"{name:<{width}}  {description}")
    return 0


def _claim_log(args, scenario_name: str) -> Path | None:
    if args.no_log:
        if args.out:
            raise CliError("--out and --no-log: choose one")
        return None
    if args.out:
        _require_suffix(args.out, "--out", (".rrd",))
        return claim(args.out, "--out")
    return default_log_path(scenario_name)


def _live_viewer(args):
    """The LiveViewer the flags ask for, or None; checked ready before the run (LiveViewer.check_ready)."""
    chosen = [mode for mode in ("connect", "spawn", "serve") if getattr(args, mode)]
    if len(chosen) > 1:
        raise CliError(f"--{chosen[0]} and --{chosen[1]}: choose one way to watch")
    if args.web_port is not None and chosen != ["serve"]:
        raise CliError("--web-port: only with --serve")
    if not chosen:
        if args.url:
            raise CliError("--url: only with --connect, --spawn or --serve")
        return None
    if args.no_log:
        raise CliError(f"--{chosen[0]} and --no-log: a live run streams its log; drop --no-log")
    from ciddp.controller.log import LiveViewer
    web_port = {} if args.web_port is None else {"web_port": args.web_port}
    live = LiveViewer(chosen[0], args.url or DEFAULT_VIEWER_URL, **web_port)
    live.check_ready()
    if live.mode == "serve":  # the link at once, to watch the run as it goes (the page is up at its first data)
        print(f"watch the run in a browser: {live.browser_link()}", file=sys.stderr, flush=True)
    return live


def cmd_run(args) -> int:
    scenario = load_scenario(args.scenario, overrides=args.set or [], plant=args.plant,
                             duration=args.duration, seed=args.seed)
    from ciddp.controller.experiment import ExperimentError, check_fits, run_experiment
    try:
        check_fits(scenario)
    except ExperimentError as e:
        if args.duration is None:
            raise
        raise CliError(f"{e} (from --duration)") from None  # a flag's error names the flag
    live = _live_viewer(args)
    # Every output claimed before the run: a long run never ends in "file exists".
    check_distinct([(flag, path) for flag, path in (("--out", args.out), ("--json", args.json)) if path])
    json_path = log_path = None
    try:
        if args.json:
            json_path = claim(args.json, "--json")
        log_path = _claim_log(args, scenario.name)
        logger = None
        if log_path:
            from ciddp.controller.log import RunLogger  # imported here: rerun loads only when a run logs
            logger = RunLogger(log_path, scenario=scenario_to_dict(scenario), files=read_files(scenario),
                               claimed=True, live=live)
        sinks = [ProgressPrinter(sys.stderr)] + ([logger] if logger else [])
        trace = run_experiment(scenario, sinks=sinks)
    except BaseException:
        release(json_path)  # what the run never wrote is not left behind
        release(log_path)
        raise

    interrupted = trace.interrupted
    summary = summarize(trace, scenario, interrupted=interrupted)
    if logger:
        logger.write_summary(summary)
        print(f"log: {log_path}", file=sys.stderr)
    print(format_summary(summary), flush=True)
    if json_path:
        write_json(json_path, summary, "--json", claimed=True)
    if live is not None and live.mode == "serve" and not interrupted:
        _serve_until_interrupted(live)
    if logger:
        logger.finish()
    if trace.diverged:
        print(f"ciddp: the plant diverged, which ended the run: {trace.diverged}", file=sys.stderr)
        return EXIT_RUN_FAILED
    return EXIT_INTERRUPTED if interrupted else 0


def _serve_until_interrupted(live) -> None:
    # The server lives as long as this process: keep it up for the viewers, as rerun's scripts do.
    print(f"serving the run at {live.url}, in a browser at {live.browser_link()}; Ctrl-C to stop",
          file=sys.stderr, flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def cmd_replay(args) -> int:
    # replay_main checks the log and every output before any work.
    from ciddp.controller.replay import replay_main
    return replay_main(args.file, args.json, args.plots, args.video, args.verify)


def cmd_bench(args) -> int:
    from ciddp.controller import bench
    print(strict_json(bench.run(quick=args.quick)), end="")
    return 0


def cmd_robots(args) -> int:
    """List the registered robots; a robot file that does not load is one error line each on stderr.

    The robots that load are listed all the same (stdout, or --json's list), so one broken file hides
    none of the others; any broken one makes the exit 2, as any bad input does."""
    from ciddp.controller.scenario import scenarios_by_robot
    from ciddp.planner import robots
    users = scenarios_by_robot()
    rows, broken = [], []
    for name in robots.names():
        try:
            robot = robots.load(name)
        except robots.RobotError as e:
            broken.append(_one_line(e))
            continue
        rows.append({"name": robot.name, "nq": robot.nq, "nu": robot.nu, "contacts": list(robot.contact_names),
                     "file": str(robot.file), "mjcf": str(robot.mjcf_path), "scenarios": users.get(name, [])})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            contacts = ", ".join(r["contacts"]) or "none"
            print(f"{r['name']:<10} nq {r['nq']}  nu {r['nu']}  contacts: {contacts}")
            print(f"{'':<10} file {display_path(Path(r['file']))}   mjcf {display_path(Path(r['mjcf']))}")
            print(f"{'':<10} scenarios: {', '.join(r['scenarios']) or 'none'}")
    for message in broken:
        print(f"ciddp: error: {message}", file=sys.stderr)
    return EXIT_USER_ERROR if broken else 0


def cmd_check_robot(args) -> int:
    from ciddp.controller.check_robot import check_robot, format_report, report_dict
    from ciddp.planner import robots
    robot = robots.load(args.robot, relative_to=Path.cwd())
    mjcf = Path(args.mjcf) if args.mjcf else robot.mjcf_path
    if args.samples < 1:
        raise CliError(f"--samples {args.samples}: must be >= 1")
    items = check_robot(robot, mjcf=mjcf, samples=args.samples, allow=tuple(args.allow or ()))
    if args.json:
        print(strict_json(report_dict(robot, items, mjcf, args.samples)), end="")
    else:
        print(format_report(robot, items, mjcf, args.samples))
    return 0 if all(item.ok or item.allowed for item in items) else 1


# ----------------------------------------------------------------------------- parser
class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (docs/design.md: never more for a user's mistake)."""

    def error(self, message: str):
        print(f"ciddp: error: {_one_line(message)} (see: {self.prog} --help)", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ciddp", description="Contact-implicit DDP MPC: run, replay and benchmark experiments.")
    parser.add_argument("--version", action="version", version=f"ciddp {_version()}")
    commands = parser.add_subparsers(dest="command", required=True,
                                     metavar="{list,run,replay,bench,sweep,robots,check-robot}")

    p = commands.add_parser("list", help="scenario names and descriptions")
    p.set_defaults(handler=cmd_list)

    p = commands.add_parser("run", help="run a scenario closed loop and log it",
                            description="Run a scenario (a name in runs/ or a .toml file).")
    p.add_argument("scenario", metavar="SCENARIO|FILE")
    p.add_argument("--plant", choices=("mujoco", "model"), help="the plant (overrides plant.kind)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds")
    p.add_argument("--seed", type=int, metavar="N", help="the seed of every random perturbation")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set cost.range_weight=10 (repeatable)")
    p.add_argument("--out", metavar="FILE.rrd",
                   help="the log file (default ./runs/out/<scenario>-<UTC>.rrd, under the current directory)")
    p.add_argument("--json", metavar="FILE", help="also write the summary as JSON to a new file")
    p.add_argument("--no-log", action="store_true", help="do not write a log")
    live = p.add_argument_group("watching the run live (rerun's flags; the .rrd is written as well)")
    live.add_argument("--connect", action="store_true", help="stream to a running viewer (at --url)")
    live.add_argument("--spawn", action="store_true",
                      help="start the native viewer (listening at --url's port) and stream to it")
    live.add_argument("--serve", action="store_true",
                      help="host a gRPC server (at --url) and a web viewer; keeps serving until Ctrl-C")
    live.add_argument("--url", metavar="URL", help=f"the viewer's gRPC URL (default {DEFAULT_VIEWER_URL})")
    live.add_argument("--web-port", metavar="PORT", type=int,
                      help="--serve's web viewer port, at --url's host (default 9090, rerun's)")
    p.set_defaults(handler=cmd_run)

    p = commands.add_parser("replay", help="summary, plots, video and verification from a log")
    p.add_argument("file", metavar="FILE.rrd")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON to a new file")
    p.add_argument("--plots", metavar="DIR", help="write plots into DIR")
    p.add_argument("--video", metavar="FILE.gif|FILE.mp4", help="render a video")
    p.add_argument("--verify", action="store_true", help="re-simulate and check the log reproduces")
    p.set_defaults(handler=cmd_replay)

    p = commands.add_parser("robots", help="the registered robots: dimensions, contacts, files, scenarios")
    p.add_argument("--json", action="store_true", help="print one JSON list")
    p.set_defaults(handler=cmd_robots)

    p = commands.add_parser("check-robot", help="compare a robot file with its MJCF (exit 1 on a mismatch)",
                            description="Compare the planner's robot (a registered name or a robot file) "
                                        "with MuJoCo's compiled MJCF: masses, inertias, ranges, limits, "
                                        "M(q), bias, sites and contact Jacobians at random configurations, "
                                        "and every MJCF feature the planner does not model (flags, condim, "
                                        "margins, other collisions, actuators, gravcomp, equalities, passive "
                                        "and fluid forces).")
    p.add_argument("robot", metavar="NAME|FILE")
    p.add_argument("--mjcf", metavar="FILE", help="another MJCF than the robot file names")
    p.add_argument("--samples", type=int, default=100, metavar="N", help="random configurations (default 100)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--allow", action="append", metavar="ITEM",
                   help="accept this item's mismatch, a perturbed plant meant (an item's name as the report "
                        "prints it, e.g. 'passive forces'; repeatable)")
    p.set_defaults(handler=cmd_check_robot)

    p = commands.add_parser("bench", help="planner and closed-loop benchmarks, as one JSON object")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.set_defaults(handler=cmd_bench)

    from ciddp.controller.sweep.cli import add_sweep_parser
    add_sweep_parser(commands)
    return parser


def _version() -> str:
    try:
        return importlib.metadata.version("ciddp")
    except importlib.metadata.PackageNotFoundError:
        return "(not installed: running from a source tree)"


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    # A warning for the user (e.g. "running interpreted CasADi") reads as one line, no source.
    return f"ciddp: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    warnings.formatwarning = _one_line_warning
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # a usage error (already printed) or --help: an exit code, not an exception
        return e.code if isinstance(e.code, int) else EXIT_USER_ERROR
    try:
        return args.handler(args)
    except KeyboardInterrupt:  # outside the experiment loop (which handles its own)
        print("ciddp: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        if isinstance(e, _user_error_types()):
            print(f"ciddp: error: {_one_line(e)}", file=sys.stderr)
            return EXIT_USER_ERROR
        raise


EXIT_BROKEN_PIPE = 128 + 13  # as a shell reports a command killed by SIGPIPE


def entry() -> None:
    """The `ciddp` command: main(), then the process's exit."""
    try:
        code = main()
    except BrokenPipeError:
        # The reader of our output went away (`ciddp ... | head`): nothing to say, and no one to say it to.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = EXIT_BROKEN_PIPE
    log = sys.modules.get("ciddp.controller.log")  # imported only by the commands that log
    if log is not None and log.abandoned_streams():
        # rerun would wait at exit, without end, for a live viewer that stopped reading or a
        # log file it could not write; the other logs are closed, so leave without that wait.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
