"""The `ciddp` command line: user errors are one line and exit 2; run drives the sinks.

Subprocess tests run `python -m ciddp.controller.cli` with this interpreter (the
venv's). `run` itself is tested in-process against a fake experiment and a
fake logger, so it does not depend on the planner or rerun.
"""

import io
import json
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from ciddp.controller import cli
from ciddp.controller.experiment import ExperimentError
from ciddp.controller.progress import ProgressPrinter
from ciddp.controller.scenario import REPO_ROOT, load_scenario
from ciddp.controller.summary import summarize
from ciddp.controller.trace import Trace
from samples import MINIMAL_HOPPER, default_sigint

DEFAULT = cli.default_log_path  # before any test monkeypatches it


def ciddp(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ciddp.controller.cli", *args], capture_output=True, text=True,
                          cwd=cwd or REPO_ROOT, timeout=120)


def assert_one_line_error(result, *words):
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("ciddp: error: "), lines[0]
    for word in words:
        assert word in lines[0], lines[0]



# ----------------------------------------------------------------------------- subprocess
def test_list_prints_every_scenario(tmp_path):
    result = ciddp("list", cwd=tmp_path)  # from any directory
    assert result.returncode == 0, result.stderr
    names = [line.split()[0] for line in result.stdout.splitlines()]
    assert {"hop_in_place", "sideways_hop", "hop_forward", "cartpole_swingup"} <= set(names)
    assert "hop in place" in result.stdout


@pytest.mark.parametrize("what, text, words", [
    ("unknown key", MINIMAL_HOPPER + "[model]\nrhoo = 1\n", ["model.rhoo", "unknown key"]),
    ("wrong type", MINIMAL_HOPPER.replace("duration = 1.0", 'duration = "long"'), ["duration", "expected a number"]),
    ("wrong length", MINIMAL_HOPPER.replace("control = [1e-2, 1e-4]", "control = [1e-2]"),
     ["cost.control", "expected 2 numbers, got 1"]),
    ("TOML syntax error", MINIMAL_HOPPER + "[model\n", ["TOML syntax error"]),
])
def test_a_bad_scenario_file_is_one_line_and_exit_2(tmp_path, what, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert_one_line_error(ciddp("run", str(path), "--no-log"), str(path), *words)


def test_a_missing_file_is_one_line_and_exit_2(tmp_path):
    missing = tmp_path / "missing.toml"
    assert_one_line_error(ciddp("run", str(missing)), str(missing), "no such file")
    assert_one_line_error(ciddp("run", "no_such_scenario"), "no_such_scenario")


@pytest.mark.parametrize("args, words", [
    (["run", "hop_in_place", "--set", "model.rho=-1"], ["model.rho", ">= 0"]),
    (["run", "hop_in_place", "--set", "duration"], ["key=value"]),
    (["run", "hop_in_place", "--seed", "abc"], ["--seed"]),
    (["run", "hop_in_place", "--plant", "gazebo"], ["--plant"]),
    (["run", "hop_in_place", "--duration", "-1"], ["duration", "> 0", "(from --duration)"]),
    (["run", "hop_in_place", "--duration", "0.0001"], ["one plant step", "(from --duration)"]),
    (["run", "hop_in_place", "--seed", "-2"], ["seed", ">= 0", "(from --seed)"]),
    (["run", "hop_in_place", "--duration", "1e5", "--no-log"],
     ["duration", "GB of memory", "shorter pieces", "(from --duration)"]),
    (["run", "hop_in_place", "--connect", "--no-log"], ["--no-log"]),
    (["run", "hop_in_place", "--connect", "--serve"], ["choose one"]),
    (["run", "hop_in_place", "--connect", "--web-port", "9091"], ["--web-port", "only with --serve"]),
    (["run", "hop_in_place", "--serve", "--web-port", "70000"], ["--web-port 70000", "[1, 65535]"]),
    (["run", "hop_in_place", "--url", "rerun+http://127.0.0.1:9/proxy"], ["--url", "--connect"]),
    (["run", "hop_in_place", "--connect", "--url", "http://x"], ["--url", "rerun+http"]),
    (["run", "hop_in_place", "--connect", "--url", "rerun+http://127.0.0.1:9/proxy"], ["no viewer listening"]),
    (["run", "hop_in_place", "--out", "x.txt"], ["--out", ".rrd"]),
    (["run", "hop_in_place", "--out", "x.rrd", "--no-log"], ["--no-log"]),
    (["frobnicate"], ["frobnicate"]),
    ([], ["required"]),
    (["replay", "no_such_log.rrd"], ["no_such_log.rrd", "no such file"]),
])
def test_bad_command_lines_are_one_line_and_exit_2(args, words):
    result = ciddp(*args)
    assert_one_line_error(result, *words)
    if "--set" not in args:  # a flag's error names the flag, not --set
        assert "(from --set)" not in result.stderr


def test_a_huge_duration_in_a_file_is_refused_before_any_work(tmp_path):
    path = tmp_path / "long.toml"
    path.write_text(MINIMAL_HOPPER.replace("duration = 1.0", "duration = 1e12"))
    assert_one_line_error(ciddp("run", str(path), "--out", str(tmp_path / "x.rrd")), "GB of memory")
    assert not (tmp_path / "x.rrd").exists()


def test_version():
    result = ciddp("--version")
    assert result.returncode == 0 and result.stdout.startswith("ciddp "), result.stdout + result.stderr
    import importlib.metadata
    assert result.stdout.split()[1] == importlib.metadata.version("ciddp")


def test_a_directory_given_as_a_log_or_a_scenario_is_one_line(tmp_path):
    assert_one_line_error(ciddp("replay", str(tmp_path)), str(tmp_path), "is a directory")
    assert_one_line_error(ciddp("run", str(tmp_path)), str(tmp_path), "directory")


def test_out_onto_an_existing_file_refuses_and_leaves_it_untouched(tmp_path):
    existing = tmp_path / "earlier.rrd"
    existing.write_bytes(b"an earlier run")
    before = existing.stat().st_mtime_ns
    assert_one_line_error(ciddp("run", "hop_in_place", "--out", str(existing)), str(existing), "already exists")
    assert existing.read_bytes() == b"an earlier run" and existing.stat().st_mtime_ns == before


@pytest.fixture
def unwritable_dir(tmp_path):
    """A directory this process cannot create files in (root ignores permission bits: /sys then)."""
    import os
    if os.geteuid() == 0:
        yield Path("/sys")
        return
    d = tmp_path / "read-only"
    d.mkdir()
    d.chmod(0o555)
    yield d
    d.chmod(0o755)


def test_output_to_a_reader_that_went_away_is_no_traceback():
    """`ciddp sweep report DIR | head` ended in a BrokenPipeError traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "ciddp.controller.cli", "list"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=REPO_ROOT)
    proc.stdout.close()   # the reader is gone before anything is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == cli.EXIT_BROKEN_PIPE and err == "", err


def test_a_plant_that_diverges_ends_the_run_with_its_summary_its_log_and_exit_1(tmp_path):
    """It was exit 2 as if the input were refused, mid-run, with no summary and no log line, and the
    log replayed as a plain short run."""
    (tmp_path / "shove.toml").write_text('extends = "hop_in_place"\nduration = 0.5\n'
                                         '[[plant.pushes]]\ntime = 0.2\nimpulse = [1e6, 0.0]\n')
    result = ciddp("run", "shove.toml", "--out", "shove.rrd", "--json", "s.json", cwd=tmp_path)
    assert result.returncode == 1, result.stderr
    assert "shove: hopper on the mujoco plant, seed 0, 0.201 s simulated  [DIVERGED]" in result.stdout
    ours = [line for line in result.stderr.splitlines() if line.startswith(("ciddp:", "log:"))]
    assert ours[0] == "log: shove.rrd" and len(ours) == 2
    assert ours[1].startswith("ciddp: the plant diverged, which ended the run: step 201: MuJoCo acceleration diverged")
    assert json.loads((tmp_path / "s.json").read_text())["diverged"].startswith("step 201: ")
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists() and "WARNING" not in result.stdout + result.stderr
    replayed = ciddp("replay", "shove.rrd", "--verify", cwd=tmp_path)
    assert replayed.returncode == 0 and "0.201 s simulated  [DIVERGED]" in replayed.stdout
    assert "verified: 201 plant steps" in replayed.stdout


FULL_DISK_RUN = """
import resource, sys
import ciddp.controller.log.writer as writer
writer.FILE_FLUSH_TIMEOUT_S = 2.0   # the wait before a failed file writer is given up: short, for the test
resource.setrlimit(resource.RLIMIT_FSIZE, (1_500_000, 1_500_000))   # as a full disk: writes fail past 1.5 MB
from ciddp.controller.cli import entry
sys.argv = ["ciddp", "run", "hop_in_place", "--duration", "10", "--out", "full.rrd", "--json", "s.json"]
entry()
"""


def test_a_log_that_cannot_be_written_is_one_line_and_the_run_ends(tmp_path):
    """A full disk (here a file-size limit): rerun's file writer fails and an unbounded flush waited
    for it for ever, deaf to Ctrl-C, leaving an empty --json file behind."""
    result = subprocess.run([sys.executable, "-c", FULL_DISK_RUN], capture_output=True, text=True, cwd=tmp_path,
                            timeout=60, env={**__import__("os").environ, "PYTHONPATH": str(REPO_ROOT)})
    ours = [line for line in result.stderr.splitlines() if line.startswith("ciddp:")]
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    # rerun says either that its writer thread shut down or that the flush timed out
    assert len(ours) == 1 and ours[0].startswith("ciddp: error: full.rrd: cannot write the log (")
    assert "re_log" not in result.stderr and "\x1b[" not in result.stderr, result.stderr  # no raw rerun line
    assert ours[0].endswith("; is the disk full?); it is readable up to its last complete chunk"), ours
    assert not (tmp_path / "s.json").exists()   # the claimed output is not left behind
    from ciddp.controller.log import read_run
    run = read_run(tmp_path / "full.rrd")
    assert run.trace.n_plant > 1000 and run.interrupted


@pytest.mark.parametrize("flag", ["--out", "--json"])
def test_an_output_under_a_file_or_in_an_unwritable_dir_is_one_line_before_the_run(
        tmp_path, unwritable_dir, fake_experiment, capsys, flag):
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    name = "x.rrd" if flag == "--out" else "x.json"
    for target, words in ((a_file / name, [str(a_file), "is a file, not a directory"]),
                          (a_file / "deeper" / name, [str(a_file), "is a file"]),
                          (unwritable_dir / name, ["cannot create", "ermission denied"])):
        assert cli.main(["run", "hop_in_place", flag, str(target)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"ciddp: error: {flag} {target}: "), err
        assert all(w in err for w in words), err
    assert fake_experiment["calls"] == 0 and a_file.read_text() == "mine"
    assert not (tmp_path / "runs").exists()  # no default log was claimed either


def test_json_onto_an_existing_file_refuses(tmp_path):
    existing = tmp_path / "summary.json"
    existing.write_text("{}")
    assert_one_line_error(ciddp("run", "hop_in_place", "--no-log", "--json", str(existing)), "already exists")
    assert existing.read_text() == "{}"


def test_help_exits_0():
    result = ciddp("run", "--help")
    assert result.returncode == 0 and "--set" in result.stdout


# ----------------------------------------------------------------------------- run, in-process
def synthetic_trace(scenario, n_plant=100, n_mpc=20) -> Trace:
    nx, nu, N = scenario.nx, scenario.nu, 4
    x = np.tile(np.asarray(scenario.initial_state), (n_plant, 1))
    foot = np.zeros(n_plant)
    foot[30:60] = 0.05  # one 30 ms flight: the foot up and unloaded
    force = np.zeros((n_plant, 1, 2))
    force[:, 0, 0] = np.where(foot > 0, 0.0, 40.0)
    return Trace.from_arrays(
        0.001, 0.005, t=np.arange(n_plant) * 0.001, x=x, u=np.zeros((n_plant, nu)), force=force,
        contact_height=np.reshape(foot, (n_plant, 1)), x_ref=x.copy(), mpc_t=np.arange(n_mpc) * 0.005, cost=np.zeros(n_mpc),
        iterations=np.ones(n_mpc, dtype=np.int64), alpha=np.ones(n_mpc), regularization=np.zeros(n_mpc),
        solve_ms=np.full(n_mpc, 2.0), failed=np.zeros(n_mpc, dtype=bool), wall_s=np.arange(n_mpc) * 0.001,
        X_plan=np.zeros((n_mpc, N + 1, nx)), U_plan=np.zeros((n_mpc, N, nu)), impulse_plan=np.zeros((n_mpc, N, 1, 2)))


class FakeLogger:
    instances = []

    def __init__(self, path, scenario=None, files=None, claimed=False, live=None):
        self.path, self.calls, self.summary = Path(path), [], None
        self.claimed, self.live = claimed, live
        FakeLogger.instances.append(self)

    def start(self, trace, scenario):
        self.calls.append("start")

    def update(self, trace, t):
        self.calls.append("update")

    def close(self, trace):
        self.calls.append("close")

    def write_summary(self, summary):
        self.calls.append("write_summary")
        self.summary = summary

    def finish(self):
        self.calls.append("finish")


@pytest.fixture
def fake_experiment(monkeypatch):
    """A controller.experiment whose run_experiment drives the sinks over a synthetic trace."""
    state = {"interrupt": False, "calls": 0, "scenario": None, "sinks": None, "raise": None}

    def run_experiment(scenario, sinks=()):
        state["calls"] += 1
        state["scenario"], state["sinks"] = scenario, list(sinks)
        if state["raise"] is not None:
            raise state["raise"]
        trace = synthetic_trace(scenario)
        for sink in sinks:
            sink.start(trace, scenario)
        for t in trace.mpc_t:
            for sink in sinks:
                sink.update(trace, float(t))
        trace.interrupted = state["interrupt"]
        for sink in sinks:
            sink.close(trace)
        return trace

    module = types.ModuleType("ciddp.controller.experiment")
    module.run_experiment = run_experiment
    module.check_fits = lambda scenario: None
    module.ExperimentError = ExperimentError
    module.bench_closed_loop = lambda quick=False: {"closed_loop_rtf": 12.5}
    monkeypatch.setitem(sys.modules, "ciddp.controller.experiment", module)
    log_module = types.ModuleType("ciddp.controller.log")
    log_module.RunLogger = FakeLogger
    monkeypatch.setitem(sys.modules, "ciddp.controller.log", log_module)
    FakeLogger.instances = []
    return state


def test_run_drives_the_sinks_and_prints_and_writes_the_summary(fake_experiment, tmp_path, capsys):
    out, summary_json = tmp_path / "run.rrd", tmp_path / "summary.json"
    code = cli.main(["run", "hop_in_place", "--duration", "0.5", "--seed", "3", "--set", "model.rho=0.2",
                     "--out", str(out), "--json", str(summary_json)])
    assert code == 0
    scenario = fake_experiment["scenario"]
    assert (scenario.duration, scenario.seed, scenario.model.rho) == (0.5, 3, 0.2)
    (logger,) = FakeLogger.instances
    assert logger.path == out and logger.claimed  # claimed (created empty) before the run
    assert logger.calls == ["start"] + ["update"] * 20 + ["close", "write_summary", "finish"]
    assert any(isinstance(s, ProgressPrinter) for s in fake_experiment["sinks"])
    stdout = capsys.readouterr().out
    assert "hop_in_place" in stdout and "hops              1" in stdout and "0 of 20" in stdout
    written = json.loads(summary_json.read_text())
    assert written == logger.summary
    assert written["hops"] == 1 and written["interrupted"] is False and written["seed"] == 3


def test_run_without_a_log_uses_no_logger(fake_experiment, capsys):
    assert cli.main(["run", "hop_in_place", "--no-log"]) == 0
    assert FakeLogger.instances == []
    assert [type(s) for s in fake_experiment["sinks"]] == [ProgressPrinter]


def test_the_default_log_is_under_runs_out_of_the_current_directory(fake_experiment, monkeypatch, tmp_path,
                                                                     capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", "cartpole_swingup"]) == 0
    (logger,) = FakeLogger.instances
    assert logger.path.parent == Path("runs") / "out" and logger.claimed
    assert logger.path.name.startswith("cartpole_swingup-") and logger.path.suffix == ".rrd"
    assert (tmp_path / logger.path).is_file()
    assert f"log: {logger.path}" in capsys.readouterr().err


def test_default_log_names_never_collide(tmp_path):
    first = DEFAULT("hop_in_place", tmp_path, "20260101T000000Z")
    assert first == tmp_path / "hop_in_place-20260101T000000Z.rrd" and first.is_file()
    second = DEFAULT("hop_in_place", tmp_path, "20260101T000000Z")
    assert second == tmp_path / "hop_in_place-20260101T000000Z-1.rrd" and second.is_file()
    assert DEFAULT("hop_in_place", tmp_path, "20260101T000000Z").name == "hop_in_place-20260101T000000Z-2.rrd"
    assert len(cli.utc_stamp()) == len("20260101T000000Z") and cli.utc_stamp().endswith("Z")


def test_runs_started_in_the_same_second_each_get_their_own_log(tmp_path):
    """The next free name is taken with O_EXCL: racing claims never share a name."""
    import threading
    got, start = [], threading.Barrier(8)

    def claim():
        start.wait()
        got.append(DEFAULT("hop_in_place", tmp_path, "20260101T000000Z"))
    threads = [threading.Thread(target=claim) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(got)) == 8 and all(p.is_file() for p in got)
    assert {p.name for p in got} == {"hop_in_place-20260101T000000Z.rrd"} | {
        f"hop_in_place-20260101T000000Z-{k}.rrd" for k in range(1, 8)}


@pytest.mark.parametrize("name, stem", [("../../escaped", "escaped"), ("", "run"), ("a/b c", "a_b_c"),
                                        ("..", "run")])
def test_a_scenario_name_is_a_safe_file_name(fake_experiment, monkeypatch, tmp_path, capsys, name, stem):
    monkeypatch.chdir(tmp_path)
    scenario = tmp_path / "odd.toml"
    scenario.write_text(f"name = {json.dumps(name)}\n" + MINIMAL_HOPPER)
    assert cli.main(["run", str(scenario)]) == 0
    (logger,) = FakeLogger.instances
    assert (tmp_path / logger.path).resolve().parent == (tmp_path / "runs" / "out").resolve()
    assert logger.path.name.startswith(f"{stem}-")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["odd.toml", "runs"]


def test_an_interrupted_run_prints_what_ran_and_exits_130(fake_experiment, tmp_path, capsys):
    fake_experiment["interrupt"] = True
    summary_json = tmp_path / "s.json"
    code = cli.main(["run", "hop_in_place", "--out", str(tmp_path / "r.rrd"), "--json", str(summary_json)])
    assert code == 130
    assert "INTERRUPTED" in capsys.readouterr().out
    assert json.loads(summary_json.read_text())["interrupted"] is True
    assert FakeLogger.instances[0].summary["interrupted"] is True


def test_file_checks_happen_before_the_run(fake_experiment, tmp_path, capsys):
    existing = tmp_path / "s.json"
    existing.write_text("keep")
    assert cli.main(["run", "hop_in_place", "--no-log", "--json", str(existing)]) == 2
    assert fake_experiment["calls"] == 0 and existing.read_text() == "keep"
    assert "already exists" in capsys.readouterr().err


def test_out_and_json_naming_the_same_file_are_one_line_before_the_run(fake_experiment, monkeypatch, tmp_path,
                                                                       capsys):
    monkeypatch.chdir(tmp_path)
    same = tmp_path / "same.rrd"
    assert cli.main(["run", "hop_in_place", "--out", "same.rrd", "--json", str(same)]) == 2
    err = capsys.readouterr().err
    assert err == f"ciddp: error: --out same.rrd and --json {same}: the same path; give each output its own name\n"
    assert fake_experiment["calls"] == 0 and not same.exists()


def test_a_run_that_fails_leaves_no_empty_outputs_behind(fake_experiment, monkeypatch, tmp_path, capsys):
    import ciddp.controller.plant as plant

    class PlantError(Exception):
        pass

    monkeypatch.setattr(plant, "PlantError", PlantError, raising=False)
    fake_experiment["raise"] = PlantError("the plant cannot start")
    out, summary = tmp_path / "run.rrd", tmp_path / "s.json"
    assert cli.main(["run", "hop_in_place", "--out", str(out), "--json", str(summary)]) == 2
    assert fake_experiment["calls"] == 1 and not out.exists() and not summary.exists()
    # nor the directories made for them; one that held something before is kept
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "mine.txt").write_text("mine")
    out, summary = tmp_path / "kept" / "new" / "run.rrd", tmp_path / "made" / "deeper" / "s.json"
    assert cli.main(["run", "hop_in_place", "--out", str(out), "--json", str(summary)]) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["kept"]
    assert [p.name for p in (tmp_path / "kept").iterdir()] == ["mine.txt"]


def test_a_plant_error_is_a_user_error_but_a_bug_is_loud(fake_experiment, monkeypatch, capsys):
    import ciddp.controller.plant as plant

    class PlantError(Exception):
        pass

    monkeypatch.setattr(plant, "PlantError", PlantError, raising=False)
    fake_experiment["raise"] = PlantError("mjcf/hopper.xml: no such file")
    assert cli.main(["run", "hop_in_place", "--no-log"]) == 2
    err = capsys.readouterr().err
    assert err == "ciddp: error: mjcf/hopper.xml: no such file\n"
    fake_experiment["raise"] = RuntimeError("a bug")
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["run", "hop_in_place", "--no-log"])


def test_interrupt_outside_the_loop_exits_130(fake_experiment, capsys):
    fake_experiment["raise"] = KeyboardInterrupt()
    assert cli.main(["run", "hop_in_place", "--no-log"]) == 130


# ----------------------------------------------------------------------------- replay, bench
def test_replay_delegates_to_replay_main(monkeypatch, tmp_path):
    log = tmp_path / "run.rrd"
    log.write_bytes(b"rrd")
    seen = {}
    module = types.ModuleType("ciddp.controller.replay")
    module.replay_main = lambda *args: seen.setdefault("args", args) and 0
    monkeypatch.setitem(sys.modules, "ciddp.controller.replay", module)
    code = cli.main(["replay", str(log), "--json", str(tmp_path / "s.json"), "--plots", str(tmp_path / "p"),
                     "--video", str(tmp_path / "v.gif"), "--verify"])
    assert code == 0
    assert seen["args"] == (str(log), str(tmp_path / "s.json"), str(tmp_path / "p"), str(tmp_path / "v.gif"), True)


def test_replay_reports_a_corrupt_log_in_one_line(monkeypatch, tmp_path, capsys):
    log = tmp_path / "run.rrd"
    log.write_bytes(b"garbage")

    class LogError(Exception):
        pass

    def replay_main(*args):
        raise LogError(f"{log}: truncated or corrupt .rrd file")

    replay = types.ModuleType("ciddp.controller.replay")
    replay.replay_main = replay_main
    log_module = types.ModuleType("ciddp.controller.log")
    log_module.LogError = LogError
    monkeypatch.setitem(sys.modules, "ciddp.controller.replay", replay)
    monkeypatch.setitem(sys.modules, "ciddp.controller.log", log_module)
    assert cli.main(["replay", str(log)]) == 2
    assert capsys.readouterr().err == f"ciddp: error: {log}: truncated or corrupt .rrd file\n"


def test_run_and_replay_write_the_same_strict_json(tmp_path, capsys):
    """One writer for both: NaN and infinities become null, and a strict parser reads the file."""
    from ciddp.controller.outputs import strict_json
    from ciddp.controller.replay import replay_main
    scenario = load_scenario("hop_in_place")
    trace = synthetic_trace(scenario)
    trace.solve_ms[:] = np.nan          # a summary with NaN in it (its solve-time percentiles)
    summary = summarize(trace, scenario)
    assert any(isinstance(v, float) and v != v for v in json.loads(json.dumps(summary["solve_ms"])).values())
    run_json, replay_json = tmp_path / "run.json", tmp_path / "replay.json"
    cli.write_json(run_json, summary)
    from ciddp.controller.log import RunLogger
    from ciddp.controller.scenario import read_files, scenario_to_dict
    logger = RunLogger(tmp_path / "run.rrd", scenario=scenario_to_dict(scenario), files=read_files(scenario))
    logger.start(trace)
    logger.close(trace)
    logger.write_summary(summary)
    assert replay_main(tmp_path / "run.rrd", json_path=replay_json) == 0

    def strict(text):
        return json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in strict JSON"))
    assert run_json.read_text() == replay_json.read_text() == strict_json(summary)
    assert strict(run_json.read_text())["solve_ms"]["p50"] is None


def test_replay_refuses_a_bad_video_name(tmp_path, capsys):
    log = tmp_path / "run.rrd"
    log.write_bytes(b"rrd")
    assert cli.main(["replay", str(log), "--video", str(tmp_path / "v.avi")]) == 2
    assert "--video" in capsys.readouterr().err


def test_bench_prints_one_json_object(monkeypatch, capsys):
    bench = types.ModuleType("ciddp.controller.bench")
    bench.run = lambda quick=False: {"hopper": {"iteration_ms": {"median": 0.1}}, "quick": quick,
                                     "baselines": {"fd_linearize": {"ratio": float("nan")}}}
    monkeypatch.setitem(sys.modules, "ciddp.controller.bench", bench)
    import ciddp.controller as controller
    monkeypatch.setattr(controller, "bench", bench, raising=False)
    assert cli.main(["bench", "--quick"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result == {"hopper": {"iteration_ms": {"median": 0.1}}, "quick": True,
                      "baselines": {"fd_linearize": {"ratio": None}}}  # strict JSON: NaN is null


# ----------------------------------------------------------------------------- progress
class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class Scenarioish:
    duration = 3.0


def test_progress_to_a_file_is_a_few_plain_lines_and_few_clock_reads():
    stream, clock = io.StringIO(), FakeClock()
    reads = []

    def counting_clock():
        reads.append(clock.now)
        return clock.now
    printer = ProgressPrinter(stream, file_interval_s=1.0, clock=counting_clock)
    trace = Trace(8, 2, 4, 0.001, 0.005, n_contacts=1)
    printer.start(trace, Scenarioish())
    for k in range(400):   # 400 updates over 4 s of wall time, at 1.2x real time
        clock.now = (k + 1) / 100
        printer.update(trace, 1.2 * (k + 1) / 100)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert lines[0] == "t = 0.01 / 3.00 s   real-time factor 1.2x"
    printed_at = [float(line.split()[2]) / 1.2 for line in lines]        # wall s, from each line's t
    gaps = np.diff(printed_at)
    assert 3 <= len(lines) <= 5 and np.all(gaps >= 1.0 - 1e-9) and np.all(gaps <= 1.5 + 1e-9), lines
    # Between lines the clock is read about twice per interval, not at each of the 400 updates.
    assert len(reads) <= 1 + 2 * 4 + 2, len(reads)


def test_progress_on_a_terminal_rewrites_one_line():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    stream, clock = Terminal(), FakeClock()
    printer = ProgressPrinter(stream, clock=clock)
    trace = Trace(8, 2, 4, 0.001, 0.005, n_contacts=1)
    printer.start(trace, Scenarioish())
    clock.now = 1.0
    printer.update(trace, 2.0)
    printer.close(trace)
    text = stream.getvalue()
    assert text.startswith("\rt = 2.00 / 3.00 s   real-time factor 2.0x") and text.endswith("\n")
    assert text.count("\n") == 1


def test_progress_before_any_simulated_time_shows_no_rate():
    stream, clock = io.StringIO(), FakeClock()
    printer = ProgressPrinter(stream, clock=clock)
    trace = Trace(8, 2, 4, 0.001, 0.005, n_contacts=1)
    printer.start(trace, Scenarioish())
    clock.now = 0.5    # the start-up solve took wall time, no simulated time has passed
    printer.update(trace, 0.0)
    assert stream.getvalue() == "t = 0.00 / 3.00 s   real-time factor -\n"


# ----------------------------------------------------------------------------- end to end
@pytest.mark.slow
def test_run_then_replay_report_the_same_summary(tmp_path):
    """The real loop, logger and replay: identical numbers from run and replay."""
    log, ran, replayed = tmp_path / "run.rrd", tmp_path / "run.json", tmp_path / "replay.json"
    result = ciddp("run", "hop_in_place", "--plant", "model", "--duration", "0.05",
                   "--out", str(log), "--json", str(ran))
    assert result.returncode == 0, result.stderr
    assert "hop_in_place" in result.stdout
    result = ciddp("replay", str(log), "--json", str(replayed))
    assert result.returncode == 0, result.stderr
    assert json.loads(ran.read_text()) == json.loads(replayed.read_text())


@pytest.mark.slow
def test_ctrl_c_during_a_real_run_keeps_the_log_and_exits_130(tmp_path):
    """SIGINT mid-run: the summary of what ran, exit 130, and a log that replays to the same summary."""
    import signal

    log, ran, replayed = tmp_path / "run.rrd", tmp_path / "run.json", tmp_path / "replay.json"
    proc = subprocess.Popen([sys.executable, "-m", "ciddp.controller.cli", "run", "hop_in_place", "--duration", "60",
                             "--out", str(log), "--json", str(ran)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO_ROOT,
                            preexec_fn=default_sigint)
    deadline = time.monotonic() + 120
    while not (log.exists() and log.stat().st_size > 200_000):  # a few flushes are on disk
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    summary = json.loads(ran.read_text())
    assert summary["interrupted"] is True and 0 < summary["duration_s"] < 60
    result = ciddp("replay", str(log), "--json", str(replayed))
    assert result.returncode == 0, result.stderr
    assert json.loads(replayed.read_text()) == summary
