"""ciddp sweep: the file format, conditions, the runs it makes, the table, and running them
serially, on the local pool and on Ray with identical results.

The runs are hop in place for 1 s (about 0.3 s of wall time each): the exact gradient
(rho = rho_sep = 0) hops once, from the start-up plan, and the relaxed one (0.1, 0.01)
hops again after 0.5 s, so `count(flights.start_s > 0.5) >= 1` separates them.
"""

import csv
import dataclasses
import functools
import io
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ciddp.controller import cli
from ciddp.controller import sweep as sw
from ciddp.controller.conditions import judge
from ciddp.controller.signals import time_limit
from ciddp.controller.sweep import plan as sweep_plan
from ciddp.controller.sweep import preflight
from ciddp.controller.sweep import ray as sweep_ray
from ciddp.controller.sweep import run as sweep_run
from ciddp.controller.sweep.meta import exclusive
from ciddp.controller.scenario import REPO_ROOT, load_scenario
from samples import assert_one_line_error, default_sigint

SHORT_SWEEP = """
description = "a short test sweep"
scenario = "hop_in_place"
seeds = 2
success = ["count(flights.start_s > 0.5) >= 1"]
time_limit_s = 120
[set]
duration = 1.0
[[axis]]
keys = ["model.rho", "model.rho_sep"]
values = [[0.0, 0.0], [0.1, 0.01]]
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def rows_of(directory: Path) -> list[dict]:
    return sw.RunTable(directory / sw.TABLE_NAME).rows()


def by_run(rows):
    return {r["run"]: sw.reproducible(r) for r in rows}


# ----------------------------------------------------------------------------- the shipped studies
def test_rho_ablation_is_seven_pairs_from_exact_to_relaxed_times_20_seeds():
    sweep = sw.read_sweep(REPO_ROOT / "runs/sweeps/rho_ablation.toml")
    runs = sw.Plan(sweep).runs()
    assert len(runs) == 7 * 20
    pairs = [(r.scenario.model.rho, r.scenario.model.rho_sep) for r in runs[:7]]
    assert pairs[0] == (0.0, 0.0) and pairs[-1] == (1.0, 0.1) and len(set(pairs)) == 7
    assert (0.1, 0.01) in pairs
    assert sorted({r.seed for r in runs}) == list(range(20))
    assert [c.text for c in sweep.success] == ["count(flights.start_s > 1.0) >= 3"]
    assert len({r.hash for r in runs}) == len(runs)


ROBUSTNESS = REPO_ROOT / "runs/sweeps/hopper_robustness.toml"


@functools.lru_cache(maxsize=None)  # a few seconds per study, and the tests below read each more than once
def shipped_runs(name: str) -> tuple[sw.Run, ...]:
    """The runs of runs/sweeps/<name>.toml."""
    return tuple(sw.Plan(sw.read_sweep(REPO_ROOT / f"runs/sweeps/{name}.toml")).runs())


def test_hopper_robustness_draws_500_runs_inside_the_ranges():
    runs = shipped_runs("hopper_robustness")
    assert len(runs) == 500
    plants = [r.scenario.plant for r in runs]
    assert all(0.5 <= p.mass_scale <= 2.0 for p in plants)
    assert all(0.2 <= p.friction <= 2.0 for p in plants)
    latencies = {p.latency_steps for p in plants}
    assert latencies <= set(range(21)) and {0, 20} <= latencies and len(latencies) == 21
    assert {p.actuator_noise for p in plants} == {(0.0, 0.0), (0.15, 2.0), (0.3, 4.0), (0.6, 8.0)}
    assert all(len(p.pushes) == 1 for p in plants)
    assert all(0.5 <= p.pushes[0].time <= 2.5 and -3.0 <= p.pushes[0].impulse[0] <= 3.0
               and p.pushes[0].impulse[1] == 0.0 for p in plants)
    # log-uniform: about as many draws below 1 as above
    assert 200 < sum(p.mass_scale < 1.0 for p in plants) < 300
    # draws have 4 significant digits, so the rerun command is exact and short
    assert all(float(f"{p.friction:.4g}") == p.friction for p in plants)


@pytest.mark.parametrize("study", ["hopper_robustness", "quadruped_robustness"])
def test_the_uncompensated_variant_draws_the_same_plants(study):
    """runs/sweeps/<study>_uncompensated.toml is the study on the same draws with
    mpc.latency_compensation = "none" (docs/sweeps.md compares the two per latency bin)."""
    runs = [shipped_runs(name) for name in (study, f"{study}_uncompensated")]
    assert len(runs[0]) == len(runs[1]) > 0
    for shipped, uncompensated in zip(*runs):
        assert shipped.scenario.plant == uncompensated.scenario.plant
        assert shipped.scenario.mpc.latency_compensation == "predict"
        assert uncompensated.scenario.mpc == dataclasses.replace(shipped.scenario.mpc, latency_compensation="none")


def test_quadruped_robustness_varies_the_stand_and_judges_its_criteria():
    sweep = sw.read_sweep(REPO_ROOT / "runs/sweeps/quadruped_robustness.toml")
    runs = shipped_runs("quadruped_robustness")
    assert len(runs) == 100 and {r.scenario.name for r in runs} == {"quadruped_stand"}
    assert all(r.scenario.duration == 2.0 and len(r.scenario.plant.pushes) == 1 for r in runs)
    assert {len(r.scenario.plant.actuator_noise) for r in runs} == {4}
    held = {"fell": False, "contacts": {"front": {"touchdowns": 0}, "hind": {"touchdowns": 0}},
            "pitch_rad": {"min": -0.02, "max": 0.05}, "x_drift_m": 0.01}
    assert judge(sweep.success, held)["success"]
    tipped = dict(held, pitch_rad={"min": -0.2, "max": 0.0})
    assert not judge(sweep.success, tipped)["success"]


@pytest.mark.parametrize("gait", ["pronk", "bound"])
def test_the_gait_seed_sweeps_judge_as_the_quadruped_tests_check(gait):
    """runs/sweeps/quadruped_<gait>_seeds.toml states the same criteria as test_quadruped's
    check_<gait>: a summary that meets them passes both, and each one broken fails both."""
    from test_quadruped import check_bound, check_pronk

    sweep = sw.read_sweep(REPO_ROOT / f"runs/sweeps/quadruped_{gait}_seeds.toml")
    runs = sw.Plan(sweep).runs()
    assert len(runs) == 200 and {r.scenario.name for r in runs} == {f"quadruped_{gait}"}
    flights = [{"start_s": 0.3 * i, "duration_s": 0.1, "apex_m": 0.4} for i in range(1, 10)]
    good_support = {"front_only": 0.16, "hind_only": 0.15, "both": 0.01, "none": 0.68}
    good = {"seed": 0, "flights": flights, "pitch_rad": {"min": -0.2, "max": 0.01}, "fell": False,
            "x_drift_m": -0.03, "failed_updates": 0, "x_velocity_last_2s_mps": 0.4,
            "base_height_m": {"min": 0.26, "max": 0.33}, "contacts": {},
            "gait": {"pattern": {"pronk": "pronk", "bound": "bound"}[gait],
                     "support": good_support}}
    broken = {"pronk": [{"flights": flights[:4]}, {"flights": flights[:8]},
                        {"flights": flights[:-1] + [dict(flights[-1], duration_s=0.01)]},
                        {"pitch_rad": {"min": -0.31, "max": 0.0}}, {"fell": True}, {"x_drift_m": 0.06}],
              "bound": [{"x_velocity_last_2s_mps": 0.3497}, {"base_height_m": {"min": 0.09, "max": 0.33}},
                        {"pitch_rad": {"min": -0.81, "max": 0.0}}, {"fell": True},
                        {"gait": {"pattern": "other", "support": good_support}},
                        {"gait": {"pattern": "pronk", "support": good_support}},
                        {"gait": {"pattern": "bound", "support": dict(good_support, front_only=0.049)}},
                        {"gait": {"pattern": "bound", "support": dict(good_support, hind_only=0.0)}}]}[gait]
    check = {"pronk": check_pronk, "bound": check_bound}[gait]

    def checked(summary) -> bool:
        try:
            check(summary)
        except AssertionError:
            return False
        return True

    for summary in [good] + [{**good, **change} for change in broken]:
        assert judge(sweep.success, summary)["success"] == checked(summary)
    assert checked(good) and not any(checked({**good, **change}) for change in broken)


def test_a_varied_list_element_is_merged_into_its_list_and_the_override_rebuilds_the_run():
    plan = sw.Plan(sw.read_sweep(ROBUSTNESS))
    run = plan.resolve(3, 0, plan.points()[3])
    push = run.scenario.plant.pushes[0]
    assert run.varied["plant.pushes[0].time"] == push.time
    assert run.varied["plant.pushes[0].impulse[0]"] == push.impulse[0]
    # the same scenario from the override strings alone, as `ciddp run --set` gets them
    again = load_scenario("hop_in_place", overrides=list(run.overrides), seed=run.seed)
    assert again == run.scenario and sw.scenario_hash(again) == run.hash


def test_seeds_flag_replaces_the_count_and_the_draws_are_deterministic():
    path = REPO_ROOT / "runs/sweeps/rho_ablation.toml"
    assert len(sw.Plan(sw.read_sweep(path, seeds=3)).runs()) == 21
    first = sw.Plan(sw.read_sweep(ROBUSTNESS)).points()
    assert first == sw.Plan(sw.read_sweep(ROBUSTNESS)).points() and len(first) == 500


# ----------------------------------------------------------------------------- bad sweep files
@pytest.mark.parametrize("text, words", [
    ('scenario = "hop_in_place"\nseedz = 3\n', ["seedz", "unknown key"]),
    ('seeds = 3\n', ["scenario", "missing"]),
    ('scenario = "no_such_scenario"\n', ["scenario", "no_such_scenario"]),
    ('scenario = "hop_in_place"\nseeds = 0\n', ["seeds", ">= 1"]),
    ('scenario = "hop_in_place"\nkeep_logs = "some"\n', ["keep_logs", "'failures'"]),
    ('scenario = "hop_in_place"\nsuccess = ["hops >="]\n', ["success[0]", "not an expression"]),
    ('scenario = "hop_in_place"\nsuccess = ["sqrt(hops) > 1"]\n', ["success[0]", "unknown function"]),
    ('scenario = "hop_in_place"\nsuccess = ["hops in [1, 2]"]\n', ["success[0]"]),
    ('scenario = "hop_in_place"\nsuccess = ["len(flights, 2) > 1"]\n',
     ["success[0]", "'len(flights, 2) > 1'", "len() takes one argument, got 2"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "model.rho"\nvalues = [0.0]\nuniform = [0, 1]\n',
     ["axis[0]", "exactly one of"]),
    ('scenario = "hop_in_place"\nsamples = 3\n[[axis]]\nkey = "plant.mass_scale"\nlog_uniform = [0.0, 2.0]\n',
     ["axis[0].log_uniform", "> 0"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "plant.mass_scale"\nuniform = [0.5, 2.0]\n',
     ["samples", "missing"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "seed"\nvalues = [1, 2]\n', ["axis[0].key", "seeds"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkeys = ["model.rho", "model.rho_sep"]\nvalues = [[0.1]]\n',
     ["axis[0].values[0]", "2 values"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "plant.friction"\nvalues = [0.5, -1.0]\n',
     ["run 1", "plant.friction", "must be >= 0"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "model.rhoo"\nvalues = [0.1]\n', ["model.rhoo", "unknown key"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "plant.mjcf"\nvalues = ["no/such.xml"]\n',
     ["run 0", "plant.mjcf: no/such.xml: no such file (from the sweep)"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "plant.pushes[0].time"\nvalues = [1.0]\n',
     ["plant.pushes[0].time", "no such element"]),
    ('scenario = "hop_in_place"\n[set]\nduration = -1.0\n', ["set", "duration"]),
    ('scenario = "hop_in_place"\nseeds = 1000\n[[axis]]\nkey = "model.rho"\nvalues = ' + str([i / 1000 for i in range(101)])
     + '\n', ["101000 runs, more than 100000 in one sweep: split it"]),
    ('scenario = "hop_in_place"\n[[axis]]\nkey = "model.rho"\nvalues = [0.1, 0.2, 0.1]\n',
     ["axis[0].values[2]", "0.1 is listed twice"]),
    ('scenario = "hop_in_place"\n[[axis]]\nname = "seed"\nkey = "model.rho"\nvalues = [0.1]\n',
     ["axis", "an axis named 'seed'"]),
    ('scenario = "hop_in_place"\n[set]\nmodel.rho = 0.2\n[[axis]]\nkey = "model.rho"\nvalues = [0.1]\n',
     ["set.model.rho", "also varied by an axis"]),
    ('scenario = "hop_in_place"\n[[axis]\n', ["TOML syntax error"]),
])
def test_a_bad_sweep_file_is_one_line_naming_the_file_and_the_key(tmp_path, capsys, text, words):
    path = write(tmp_path / "bad.toml", text)
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "out")])
    assert_one_line_error(code, capsys.readouterr().err, str(path), *words)
    assert not (tmp_path / "out").exists()  # nothing starts before every run is valid


def test_a_condition_on_an_unknown_summary_key_stops_before_any_run(tmp_path, capsys):
    path = write(tmp_path / "s.toml", SHORT_SWEEP.replace("count(flights.start_s > 0.5) >= 1", "hopz >= 1"))
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "out")])
    assert_one_line_error(code, capsys.readouterr().err, "success[0]", "hopz", "unknown summary key")
    assert not (tmp_path / "out").exists()


def test_a_condition_dividing_by_zero_on_the_probe_run_is_checked_without_an_error(tmp_path, monkeypatch):
    import io
    path = write(tmp_path / "s.toml", SHORT_SWEEP.replace("count(flights.start_s > 0.5) >= 1",
                                                          "hops / failed_updates > 1"))
    sweep = sw.read_sweep(path)
    monkeypatch.setattr(preflight, "probe_summary", lambda run: {"hops": 3, "failed_updates": 0})
    stream = io.StringIO()
    sw.check_conditions(sweep, sw.Plan(sweep).runs()[0], stream)   # the run fails the condition: no error
    assert stream.getvalue() == ""


def test_ray_from_an_installation_without_a_checkout_stops_before_anything_starts(tmp_path, monkeypatch, capsys):
    assert sw.ray_source_checkout() == REPO_ROOT
    monkeypatch.setattr(sweep_ray, "REPO_ROOT", tmp_path / "site-packages")
    path = write(tmp_path / "s.toml", SHORT_SWEEP)
    code = cli.main(["sweep", str(path), "--ray", "--out", str(tmp_path / "out")])
    assert_one_line_error(code, capsys.readouterr().err, "--ray needs a source checkout", "site-packages")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("address, words", [("127.0.0.1:1", ["cannot reach the cluster", "ray start --head"]),
                                            ("nowhere", ["expected HOST:PORT"])])
def test_ray_at_an_address_nothing_answers_is_one_line_before_anything_starts(tmp_path, capsys, address, words):
    """Ray's own retries went on for minutes, and the sweep's directory was already made."""
    path = write(tmp_path / "s.toml", SHORT_SWEEP)
    code = cli.main(["sweep", str(path), "--ray", address, "--out", str(tmp_path / "out")])
    assert_one_line_error(code, capsys.readouterr().err, f"--ray {address}: ", *words)
    assert not (tmp_path / "out").exists()


def test_the_default_out_directory_is_under_the_current_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert sw.DEFAULT_OUT_DIR == cli.DEFAULT_LOG_DIR / "sweeps"
    sweep = sw.read_sweep(write(tmp_path / "s.toml", SHORT_SWEEP))
    directory, _ = sw.prepare_directory(sweep, None, resume=False)
    assert directory.resolve().parent == (tmp_path / "runs" / "out" / "sweeps").resolve()
    assert (directory / sw.META_NAME).is_file()


def test_bad_flags_are_one_line(tmp_path, capsys):
    path = write(tmp_path / "s.toml", SHORT_SWEEP)
    for argv, word in [(["sweep", str(path), "--resume"], "--resume needs --out"),
                       (["sweep", str(path), "--workers", "0"], "--workers"),
                       (["sweep", "report"], "which directory"),
                       (["sweep", "report", str(tmp_path)], "not a sweep directory"),
                       (["sweep", "report", str(tmp_path), "--workers", "2"], "--workers"),
                       (["sweep", "--ray", str(path)], "required")]:
        code = cli.main(argv)
        assert_one_line_error(code, capsys.readouterr().err, word)


def test_a_used_out_directory_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    code = cli.main(["sweep", str(write(tmp_path / "s.toml", SHORT_SWEEP)), "--out", str(out)])
    assert_one_line_error(code, capsys.readouterr().err, "already exists", "--resume")
    assert [p.name for p in out.iterdir()] == ["mine.txt"]


def test_an_out_that_is_a_file_is_refused_as_a_file_and_left_alone(tmp_path, capsys):
    out = tmp_path / "afile"
    out.write_text("")
    code = cli.main(["sweep", str(write(tmp_path / "s.toml", SHORT_SWEEP)), "--out", str(out)])
    assert_one_line_error(code, capsys.readouterr().err, f"--out {out}: is a file, not a directory")
    assert out.read_text() == ""


def test_a_run_whose_plant_diverges_is_an_error_row(tmp_path):
    write(tmp_path / "shove.toml", 'extends = "hop_in_place"\nduration = 0.3\n'
                                   '[[plant.pushes]]\ntime = 0.2\nimpulse = [1e6, 0.0]\n')
    path = write(tmp_path / "s.toml", 'scenario = "shove.toml"\nseeds = 1\nsuccess = ["hops >= 0"]\n')
    result = sw.run_sweep(str(path), out=str(tmp_path / "out"), workers=1, stream=io.StringIO())
    (row,) = rows_of(result.directory)
    assert row["success"] is False and row["error"].startswith("PlantDiverged: step 201: MuJoCo acceleration")


def test_a_large_sweep_says_it_is_resolving_its_runs(tmp_path, monkeypatch):
    """Resolving takes ~10 ms a run, with nothing else printed: 10 000 runs were 85 s of silence."""
    monkeypatch.setattr(sweep_plan, "NOTE_RUNS", 3)
    plan = sw.Plan(sw.read_sweep(write(tmp_path / "s.toml", SHORT_SWEEP)))
    stream = io.StringIO()
    assert len(plan.runs(stream)) == plan.count() == 4
    assert stream.getvalue() == "s: resolving and checking 4 runs' scenarios first ...\n"


def test_a_bad_sweep_file_from_the_shell_is_one_line_and_exit_2(tmp_path):
    path = write(tmp_path / "bad.toml", 'scenario = "hop_in_place"\nkeep_logs = 1\n')
    result = subprocess.run([sys.executable, "-m", "ciddp.controller.cli", "sweep", str(path)], capture_output=True,
                            text=True, cwd=REPO_ROOT, timeout=120)
    assert_one_line_error(result.returncode, result.stderr, "bad.toml: keep_logs: expected a string")


# ----------------------------------------------------------------------------- values, rows, the table
@pytest.mark.parametrize("value", [0.1 + 0.2, 1e-05, -3.0, 7, True, "mujoco", float("inf"),
                                   [0.3, 4.0], [{"time": 1.25, "impulse": [0.4, 0.0]}]])
def test_toml_value_round_trips_exactly(value):
    import tomllib
    assert tomllib.loads(f"v = {sw.toml_value(value)}")["v"] == value


def test_flatten_summary_handles_tables_lists_of_tables_and_lists_of_numbers():
    flat = sw.flatten_summary({"hops": 2, "solve_ms": {"p50": 0.4}, "flights": [{"apex_m": 0.5, "start_s": 0.1},
                                                                              {"apex_m": 0.4, "start_s": 1.0}],
                               "forces": [3.0, 1.0], "none": [], "nothing": None})
    assert flat["hops"] == 2 and flat["solve_ms.p50"] == 0.4
    assert (flat["flights.n"], flat["flights.apex_m.min"], flat["flights.apex_m.max"]) == (2, 0.4, 0.5)
    assert json.loads(flat["flights.json"])[1]["start_s"] == 1.0
    assert (flat["forces.min"], flat["forces.max"], flat["forces.n"]) == (1.0, 3.0, 2)
    assert flat["none.n"] == 0 and flat["nothing"] is None


def record(run: int, **cells) -> dict:
    """The columns every row of a sweep has, and `cells`."""
    return {"run": run, "scenario_hash": f"sha256:{run:016x}", "seed": 0, **cells}


def test_the_table_widens_for_new_columns_and_reads_back_exactly(tmp_path):
    table = sw.RunTable(tmp_path / "runs.csv")
    table.append(record(0, error="ValueError: x, y", success=False))
    table.append(record(1, error=None, success=True, x=0.1 + 0.2, v=[0.3, 4.0]))
    rows = sw.RunTable(tmp_path / "runs.csv").rows()
    assert rows[0] == record(0, error="ValueError: x, y", success=False, x=None, v=None)
    assert rows[1]["x"] == 0.1 + 0.2 and rows[1]["success"] is True and rows[1]["v"] == "[0.3, 4.0]"
    pd = pytest.importorskip("pandas")
    # pandas' default float parser before 3.1 may round the last bit; from 3.1 it is exact (and the option deprecated)
    exact = {} if tuple(int(p) for p in pd.__version__.split(".")[:2]) >= (3, 1) else {"float_precision": "round_trip"}
    frame = pd.read_csv(tmp_path / "runs.csv", **exact)
    assert frame["x"][1] == 0.1 + 0.2 and frame["success"].tolist() == [False, True]


def test_polars_reads_the_table(tmp_path):
    pl = pytest.importorskip("polars")
    table = sw.RunTable(tmp_path / "runs.csv")
    table.append({"run": 0, "success": False, "x": None, "error": "boom"})
    table.append({"run": 1, "success": True, "x": 0.1 + 0.2, "error": None})
    frame = pl.read_csv(tmp_path / "runs.csv")
    assert frame["x"].to_list() == [None, 0.1 + 0.2] and frame["success"].to_list() == [False, True]


def three_rows(path: Path) -> str:
    """A table of runs 0-2 at `path`, and its text."""
    table = sw.RunTable(path)
    for run in range(3):
        table.append(record(run, success=True, error=None, x=0.5))
    return path.read_bytes().decode()


@pytest.mark.parametrize("cut", ["mid-line", "fewer cells"])
def test_a_last_row_cut_short_is_not_read_and_the_next_append_replaces_it(tmp_path, cut):
    path = tmp_path / "runs.csv"
    text = three_rows(path)
    partial = text[:-9] if cut == "mid-line" else text[:text.rindex(",True")] + "\r\n"
    path.write_bytes(partial.encode())
    again = sw.RunTable(path)
    assert [r["run"] for r in again.rows()] == [0, 1] and again.incomplete_line == 4
    again.append(record(2, success=False, error=None, x=0.25))
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    assert [len(cells) for cells in lines] == [6, 6, 6, 6] and path.read_bytes().endswith(b"\r\n")
    assert [(r["run"], r["success"]) for r in sw.RunTable(path).rows()] == [(0, True), (1, True), (2, False)]


ROW_1 = "1,sha256:0000000000000001,0,True,,0.5"


@pytest.mark.parametrize("old, new, words", [
    (ROW_1, ",".join(["nan"] * 6), ["line 3", "column 'run'", "got 'nan'"]),
    (ROW_1, ROW_1.replace(",0,True", ",abc,True"), ["line 3", "column 'seed'", "got 'abc'"]),
    (ROW_1, ROW_1.replace("True", "maybe"), ["line 3", "column 'success'", "True or False"]),
    (ROW_1, ROW_1 + ",extra", ["line 3", "7 cells", "6 columns"]),
    (ROW_1, ROW_1.replace("sha256:0000000000000001", "sha256:oops"), ["line 3", "column 'scenario_hash'"]),
    ("run,", "seed,", ["line 1", "'seed' appears twice"]),
], ids=["nan", "seed", "success", "extra cell", "hash", "header"])
def test_a_corrupt_table_is_one_line_naming_the_file_the_line_and_the_column(tmp_path, old, new, words):
    path = tmp_path / "runs.csv"
    text = three_rows(path)
    assert old in text
    path.write_bytes(text.replace(old, new, 1).encode())
    with pytest.raises(sw.SweepError) as caught:
        sw.RunTable(path).rows()
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)
    for word in words:
        assert word in str(caught.value)


def test_a_table_that_is_not_utf8_is_one_line_naming_its_line(tmp_path):
    path = tmp_path / "runs.csv"
    sw.RunTable(path).append(record(0, success=True, error=None))
    path.write_bytes(path.read_bytes() + b"1,sha256:\xff\r\n")
    with pytest.raises(sw.SweepError, match=r"runs.csv: line 3: not UTF-8"):
        sw.RunTable(path).rows()


def test_pending_runs_skips_what_the_table_holds_counting_repeats():
    plan = sw.Plan(sw.read_sweep(REPO_ROOT / "runs/sweeps/rho_ablation.toml", seeds=2))
    runs = plan.runs()
    repeated = runs + runs[:1]   # the same scenario twice
    done = [{"scenario_hash": runs[0].hash}, {"scenario_hash": runs[5].hash}]
    todo = sw.pending_runs(repeated, done)
    assert [r.index for r in todo] == [r.index for r in runs if r.index != 5][1:] + [runs[0].index]


def test_progress_shows_done_of_total_failures_and_an_eta():
    import io
    now = [0.0]
    stream = io.StringIO()
    progress = sw.SweepProgress("s", total=10, done=2, stream=stream, file_interval_s=0, clock=lambda: now[0])
    now[0] = 4.0
    progress.finished({"success": False, "error": "boom"})
    now[0] = 8.0
    progress.finished({"success": True})
    assert stream.getvalue().splitlines()[-1] == "s: 4/10 runs, 1 failed (1 errors), 8s elapsed, ETA 24s"


# ----------------------------------------------------------------------------- running
@pytest.fixture(scope="module")
def serial_sweep(tmp_path_factory):
    """SHORT_SWEEP (4 runs) run serially, in this process."""
    tmp = tmp_path_factory.mktemp("serial")
    path = write(tmp / "short.toml", SHORT_SWEEP)
    result = sw.run_sweep(str(path), out=str(tmp / "out"), workers=1)
    return path, result, rows_of(result.directory)


def test_a_serial_sweep_records_every_run_with_its_values_summary_and_success(serial_sweep):
    path, result, rows = serial_sweep
    assert (result.total, result.ran, result.skipped) == (4, 4, 0)
    assert sorted(r["run"] for r in rows) == [0, 1, 2, 3]
    for row in rows:
        exact = row["model.rho"] == 0.0
        assert row["success"] is (not exact), row
        assert row["error"] is None and row["wall_s"] > 0 and row["log"] is None
        assert row["hops"] >= 1 and row["duration_s"] == 1.0 and row["seed"] in (0, 1)
        assert row["scenario_hash"].startswith("sha256:")
        assert "solve_ms.p50" in row and "flights.json" in row
    meta = json.loads((result.directory / "sweep.json").read_text())
    assert meta["sessions"][0]["backend"] == "serial" and meta["sessions"][0]["runs"] == 4


def test_resume_on_a_finished_sweep_runs_nothing(serial_sweep):
    path, result, rows = serial_sweep
    before = (result.directory / sw.TABLE_NAME).read_text()
    again = sw.run_sweep(str(path), out=str(result.directory), resume=True, workers=1)
    assert (again.ran, again.skipped) == (0, 4)
    assert (result.directory / sw.TABLE_NAME).read_text() == before


def test_resume_refuses_a_directory_of_another_sweep(serial_sweep, tmp_path):
    path, result, rows = serial_sweep
    other = write(tmp_path / "short.toml", SHORT_SWEEP.replace("seeds = 2", "seeds = 3"))
    with pytest.raises(sw.SweepError, match="another sweep file"):
        sw.run_sweep(str(other), out=str(result.directory), resume=True)


QUICK_SWEEP = """
scenario = "hop_in_place"
seeds = 1
[set]
duration = 0.2
[[axis]]
key = "model.rho"
values = [0.0, 0.1]
"""


def recorded_without_running(task):
    """The row of a run that held, without running it: for what the sweep records, not the runs."""
    return {**task.run.columns(), "success": True, "failed": None, "margin": None, "conditions_failed": 0,
            "error": None, "overrides": json.dumps(list(task.run.overrides))}


def never_run(task):
    raise AssertionError(f"run {task.run.index} started")


def quick_sweep(tmp_path, text=QUICK_SWEEP) -> tuple[Path, Path]:
    """(the sweep file, its directory) of a sweep recorded without running it."""
    path = write(tmp_path / "quick.toml", text)
    result = sw.run_sweep(str(path), out=str(tmp_path / "out"), workers=1, function=recorded_without_running,
                          stream=io.StringIO())
    return path, result.directory


def test_resume_after_a_kill_mid_append_runs_the_cut_row_again_on_a_line_of_its_own(tmp_path):
    path, out = quick_sweep(tmp_path)
    table = out / sw.TABLE_NAME
    table.write_bytes(table.read_bytes()[:-20])     # killed while writing run 1's row
    stream = io.StringIO()
    resumed = sw.run_sweep(str(path), out=str(out), resume=True, workers=1, function=recorded_without_running,
                           stream=stream)
    assert (resumed.ran, resumed.skipped) == (1, 1)
    assert f"{table}: line 3 is incomplete" in stream.getvalue()
    with open(table, newline="") as f:
        lines = list(csv.reader(f))
    assert len(lines) == 3 and len({len(cells) for cells in lines}) == 1 and table.read_bytes().endswith(b"\r\n")
    assert [r["run"] for r in rows_of(out)] == [0, 1]


def test_resume_after_a_kill_runs_again_a_run_that_left_a_partial_log(tmp_path):
    """A run cut short by the kill leaves its log behind; its rerun refused to overwrite it, and the
    run became a permanent 'already exists' error."""
    path, out = quick_sweep(tmp_path, QUICK_SWEEP.replace("seeds = 1", 'seeds = 1\nkeep_logs = "all"'))
    table = out / sw.TABLE_NAME
    lines = table.read_bytes().splitlines(keepends=True)
    table.write_bytes(b"".join(lines[:2]))            # run 1 was in flight when the sweep was killed
    partial = out / "logs" / "run-00001.rrd"
    partial.parent.mkdir(exist_ok=True)
    partial.write_bytes(b"RRF2 a partial log")
    stream = io.StringIO()
    resumed = sw.run_sweep(str(path), out=str(out), resume=True, workers=1, stream=stream)
    assert (resumed.ran, resumed.skipped) == (1, 1)
    assert "removed 1 partial log(s) of runs cut short, which run again: run-00001.rrd" in stream.getvalue()
    row = rows_of(out)[1]
    assert row["run"] == 1 and row["error"] is None and Path(row["log"]) == partial.resolve()
    from ciddp.controller.log import read_run
    assert read_run(partial).complete


def test_a_second_sweep_into_a_directory_a_sweep_is_running_in_is_refused(tmp_path):
    """Two sweeps on one --out at once (a --resume started while the first ran) appended the same
    runs twice and the second overwrote the first's session record."""
    path, out = quick_sweep(tmp_path)
    table = out / sw.TABLE_NAME
    table.write_bytes(b"".join(table.read_bytes().splitlines(keepends=True)[:2]))  # run 1 still to do
    before = table.read_bytes()
    with exclusive(out):   # as the first sweep, still running, holds it
        with pytest.raises(sw.SweepError, match=f"--out {out}: another sweep is running in it"):
            sw.run_sweep(str(path), out=str(out), resume=True, workers=1, function=never_run,
                         stream=io.StringIO())
    assert table.read_bytes() == before
    resumed = sw.run_sweep(str(path), out=str(out), resume=True, workers=1, function=recorded_without_running,
                           stream=io.StringIO())
    assert resumed.ran == 1   # once the first has ended


def test_resume_refuses_rows_made_from_a_base_scenario_edited_since(tmp_path, capsys):
    write(tmp_path / "base.toml", 'extends = "hop_in_place"\nduration = 0.2\n')
    path, out = quick_sweep(tmp_path, QUICK_SWEEP.replace('"hop_in_place"', '"base.toml"'))
    more_seeds = sw.run_sweep(str(path), out=str(out), resume=True, workers=1, seeds=2,
                              function=recorded_without_running, stream=io.StringIO())
    assert (more_seeds.ran, more_seeds.skipped) == (2, 2)   # the base unchanged: only the new seed runs
    before = (out / sw.TABLE_NAME).read_bytes()
    write(tmp_path / "base.toml", 'extends = "hop_in_place"\nduration = 0.2\n[mpc]\nhorizon = 40\n')
    code = cli.main(["sweep", str(path), "--workers", "1", "--out", str(out), "--resume"])
    assert_one_line_error(code, capsys.readouterr().err, f"--resume {out}: run 0", "line 2", "base.toml",
                          "new --out")
    assert (out / sw.TABLE_NAME).read_bytes() == before


def test_resume_into_a_directory_it_cannot_write_stops_before_any_run(tmp_path):
    path, out = quick_sweep(tmp_path)
    # sweep.json cannot be replaced, as in a read-only directory: its temporary name is a directory
    (out / f"{sw.META_NAME}.tmp").mkdir()
    with pytest.raises(sw.SweepError, match=f"{out / sw.META_NAME}: cannot write"):
        sw.run_sweep(str(path), out=str(out), resume=True, workers=1, seeds=2, function=never_run)


@pytest.mark.parametrize("flags, words", [
    (["--plots", "afile/sub"], ["--plots afile/sub", "afile is a file"]),
    (["--out", "out", "--plots", "out"], ["--out out and --plots out"]),
    (["--out", "out", "--plots", "out/plots"], ["--plots out/plots: inside --out out"]),
])
def test_the_plots_directory_is_checked_before_any_run(tmp_path, monkeypatch, capsys, flags, words):
    monkeypatch.chdir(tmp_path)
    write(tmp_path / "afile", "mine")
    path = write(tmp_path / "quick.toml", QUICK_SWEEP)
    monkeypatch.setattr(sweep_run, "serial_rows", lambda tasks, function: map(never_run, tasks))
    code = cli.main(["sweep", str(path), "--workers", "1", *flags])
    assert_one_line_error(code, capsys.readouterr().err, *words)
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()
    assert (tmp_path / "afile").read_text() == "mine"


def test_a_sweep_stopped_before_any_run_finished_exits_130_without_a_report(tmp_path, monkeypatch, capsys):
    def stopped(tasks, function):
        raise KeyboardInterrupt
        yield

    monkeypatch.setattr(sweep_run, "serial_rows", stopped)
    path = write(tmp_path / "quick.toml", QUICK_SWEEP)
    assert cli.main(["sweep", str(path), "--workers", "1", "--out", str(tmp_path / "out")]) == 130
    captured = capsys.readouterr()
    assert "ciddp: error" not in captured.err and captured.out == ""     # no report of a table with no row


def test_the_rerun_command_of_a_row_reproduces_its_summary(serial_sweep, tmp_path, capsys):
    path, result, rows = serial_sweep
    row = next(r for r in rows if r["success"] is False)
    command = sw.rerun_command("hop_in_place", row["seed"], json.loads(row["overrides"]))
    assert command.startswith(f"ciddp run hop_in_place --seed {row['seed']} --set duration=1.0 ")
    assert cli.main(shlex.split(command)[1:] + ["--no-log", "--json", str(tmp_path / "s.json")]) == 0
    rerun = sw.reproducible(sw.flatten_summary(json.loads((tmp_path / "s.json").read_text())))
    recorded = sw.reproducible(row)
    common = set(rerun) & set(recorded)
    assert {"hops", "x_drift_m", "tracking_rms", "flights.json", "failed_updates"} <= common
    assert {k: rerun[k] for k in common} == {k: recorded[k] for k in common}


def test_the_pool_gives_the_serial_rows_and_no_worker_compiles(serial_sweep, tmp_path):
    path, result, serial_rows = serial_sweep
    pooled = sw.run_sweep(str(path), out=str(tmp_path / "pool"), workers=2)
    rows = rows_of(pooled.directory)
    assert by_run(rows) == by_run(serial_rows)
    assert all(r["compile_s"] == 0.0 for r in rows)
    # The wall-clock columns left out of the comparison do differ: that is why.
    serial = {r["run"]: r for r in serial_rows}
    assert any(r["real_time_factor"] != serial[r["run"]]["real_time_factor"] for r in rows)


def test_ray_gives_the_serial_rows(serial_sweep, tmp_path):
    pytest.importorskip("ray", minversion="2.0")  # a stray folder named ray on sys.path is no Ray
    path, result, serial_rows = serial_sweep
    on_ray = sw.run_sweep(str(path), out=str(tmp_path / "ray"), workers=2, ray=sw.LOCAL_RAY)
    assert by_run(rows_of(on_ray.directory)) == by_run(serial_rows)
    meta = json.loads((on_ray.directory / "sweep.json").read_text())
    assert meta["sessions"][0]["backend"] == "ray local"


RAY_HEAD = """
import sys
import ray
ray.init(address="local", num_cpus=2, include_dashboard=False)
print(ray.get_runtime_context().gcs_address, flush=True)
sys.stdin.read()      # until the test closes stdin
ray.shutdown()
"""


@pytest.mark.slow
def test_ray_on_a_running_cluster_at_its_address(serial_sweep, tmp_path):
    pytest.importorskip("ray", minversion="2.0")  # a stray folder named ray on sys.path is no Ray
    path, result, serial_rows = serial_sweep
    head = subprocess.Popen([sys.executable, "-c", RAY_HEAD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, cwd=tmp_path)
    try:
        address = head.stdout.readline().strip()
        assert address, "the Ray head did not start"
        on_ray = sw.run_sweep(str(path), out=str(tmp_path / "ray"), ray=address)
        assert by_run(rows_of(on_ray.directory)) == by_run(serial_rows)
    finally:
        head.stdin.close()
        head.wait(timeout=120)


def test_the_compiled_planners_are_built_once_before_the_pool(tmp_path, monkeypatch):
    # An empty cache and an axis that changes the compiled code (the horizon; short ones,
    # which compile quickly), another that does not: the parent compiles both libraries,
    # every worker loads them.
    monkeypatch.setenv("CIDDP_CACHE_DIR", str(tmp_path / "cache"))
    path = write(tmp_path / "h.toml", 'scenario = "hop_in_place"\nseeds = 1\n[set]\nduration = 0.1\n'
                                      '[[axis]]\nkey = "mpc.horizon"\nvalues = [4, 5]\n'
                                      '[[axis]]\nkey = "plant.friction"\nvalues = [0.5, 1.0]\n')
    plan = sw.Plan(sw.read_sweep(path))
    warm = sw.warm_compiled_cache(plan.runs())
    assert warm["libraries"] == 2 and warm["builds"] == 2   # found from the settings' marks, not by building
    # the two planners, and the plant's step in C (the same for every run: built once here too)
    assert len(list((tmp_path / "cache").glob("ciddp_hopper_*.so"))) == 2
    assert len(list((tmp_path / "cache").glob("ciddp_plant_hopper-*.so"))) == 1
    rows = rows_of(sw.run_sweep(str(path), out=str(tmp_path / "out"), workers=2).directory)
    assert len(rows) == 4 and all(r["compile_s"] == 0.0 and r["error"] is None for r in rows)


def test_runs_that_raise_or_time_out_are_rows_and_the_sweep_goes_on(tmp_path):
    # The limit leaves a loaded machine room for the short run's build; the long run would need
    # 30 s of wall time even at 20x real time, so it always hits the limit.
    # A malformed MJCF passes the scenario's checks (it is a file) and fails in the run.
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></mujoco>")
    path = write(tmp_path / "e.toml", 'scenario = "hop_in_place"\nseeds = 1\ntime_limit_s = 8\n'
                                      f'[[axis]]\nkey = "plant.mjcf"\nvalues = ["mjcf/hopper.xml", "{broken}"]\n'
                                      '[[axis]]\nkey = "duration"\nvalues = [0.2, 600.0]\n')
    rows = {(r["plant.mjcf"], r["duration"]): r
            for r in rows_of(sw.run_sweep(str(path), out=str(tmp_path / "out"), workers=2).directory)}
    assert len(rows) == 4
    assert rows[("mjcf/hopper.xml", 0.2)]["error"] is None and rows[("mjcf/hopper.xml", 0.2)]["success"]
    assert rows[("mjcf/hopper.xml", 600.0)]["error"].startswith("time limit: still running after 8 s")
    for duration in (0.2, 600.0):
        row = rows[(str(broken), duration)]
        assert row["success"] is False and "cannot load MJCF" in row["error"], row["error"]


def _work_that_swallows_errors(until_s: float, swallowed_share: float) -> int:
    """Busy work until until_s (monotonic) of which swallowed_share of the time is inside a
    try/except Exception that ignores what it catches (as rerun's calls do); returns the loops."""
    loops = 0
    while time.monotonic() < until_s:
        try:
            end = time.monotonic() + 0.01 * swallowed_share
            while time.monotonic() < end:
                pass
        except Exception:
            pass
        end = time.monotonic() + 0.01 * (1 - swallowed_share)
        while time.monotonic() < end:
            pass
        loops += 1
    return loops


def test_a_time_limit_that_something_swallows_still_ends_the_run():
    """rerun catches errors in its calls: the alarm landing there was lost, and the run, past its
    limit, was counted a success. The alarm fires again; a block that ends normally after it raises."""
    before = signal.getsignal(signal.SIGALRM)
    started = time.monotonic()
    with pytest.raises(sw.RunTimeLimit, match="still running after 0.05 s"):
        with time_limit(0.05):
            _work_that_swallows_errors(time.monotonic() + 5.0, swallowed_share=0.5)
    assert time.monotonic() - started < 2.0  # a repeat of the alarm lands outside the swallowing part
    started = time.monotonic()
    with pytest.raises(sw.RunTimeLimit):
        with time_limit(0.05):  # every alarm swallowed: the block runs out, then raises
            _work_that_swallows_errors(time.monotonic() + 0.5, swallowed_share=1.0)
    # nothing of the limit outlives its block: no alarm pending, the handler put back
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0) and signal.getsignal(signal.SIGALRM) is before


def test_a_run_whose_alarm_landed_in_another_error_is_a_time_out(monkeypatch):
    task = _task_list(1)[0]
    task = dataclasses.replace(task, time_limit_s=0.05)

    def build_that_fails_once_timed_out(scenario):
        try:
            time.sleep(0.2)   # the alarm lands here, in an import, say, which fails in its own way
        except sw.RunTimeLimit:
            raise ImportError("initialization failed") from None
    import ciddp.controller.experiment as experiment
    monkeypatch.setattr(experiment, "build", build_that_fails_once_timed_out)
    row = sw.execute(task)
    assert row["error"] == "time limit: still running after 0.05 s" and row["success"] is False


def _sleep_ignoring_the_alarm(task):
    signal.signal(signal.SIGALRM, signal.SIG_IGN)   # as a run stuck in C would
    time.sleep(60)


def _die(task):
    os._exit(3)


def _quick(task):
    return {"run": task.run.index, "ok": True}


def _task_list(n):
    plan = sw.Plan(sw.read_sweep(REPO_ROOT / "runs/sweeps/rho_ablation.toml", seeds=1))
    return [sw.Task(run, (), None, "none", 1.0) for run in plan.runs()[:n]]


@pytest.mark.parametrize("function, error", [(_sleep_ignoring_the_alarm, "time limit: killed after 1 s"),
                                             (_die, "worker process died (exit code 3)")])
def test_a_stuck_or_dead_worker_is_replaced_and_its_run_recorded(function, error):
    tasks = _task_list(3)
    rows = list(sw.pool_rows(tasks, 2, function, hard_limit_s=1.0))
    assert sorted(r["run"] for r in rows) == [0, 1, 2]
    assert all(r["error"] == error and r["success"] is False for r in rows)
    assert sorted(r["run"] for r in sw.pool_rows(tasks, 2, _quick)) == [0, 1, 2]


def test_logs_kept_for_failures_only(tmp_path):
    path = write(tmp_path / "k.toml", SHORT_SWEEP.replace("seeds = 2", "seeds = 1")
                 .replace('time_limit_s = 120', 'time_limit_s = 120\nkeep_logs = "failures"'))
    result = sw.run_sweep(str(path), out=str(tmp_path / "out"), workers=1)
    rows = {r["model.rho"]: r for r in rows_of(result.directory)}
    assert rows[0.1]["log"] is None
    kept = Path(rows[0.0]["log"])
    assert kept.is_file() and kept.parent == (result.directory / "logs").resolve()
    assert [p.name for p in kept.parent.iterdir()] == [kept.name]
    from ciddp.controller.log import read_run
    assert read_run(kept).summary["hops"] == rows[0.0]["hops"]


def test_an_interrupted_sweep_keeps_its_finished_runs_and_resume_completes_it(tmp_path):
    path = write(tmp_path / "short.toml", SHORT_SWEEP)
    calls = []

    def interrupt_the_third(task):
        calls.append(task.run.index)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return sw.execute(task)

    first = sw.run_sweep(str(path), out=str(tmp_path / "out"), workers=1, function=interrupt_the_third)
    assert first.interrupted and first.ran == 2 and len(rows_of(first.directory)) == 2
    second = sw.run_sweep(str(path), out=str(first.directory), resume=True, workers=1)
    assert (second.ran, second.skipped) == (2, 2)
    assert sorted(r["run"] for r in rows_of(first.directory)) == [0, 1, 2, 3]


def pool_sweep_with_rows(tmp_path, lines: int, output) -> tuple:
    """(process, path, out) of a 10-run pool sweep in a subprocess, once its table has `lines` lines."""
    path = write(tmp_path / "short.toml", SHORT_SWEEP.replace("seeds = 2", "seeds = 5"))
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, "-m", "ciddp.controller.cli", "sweep", str(path), "--workers", "2",
                                "--out", str(out)], cwd=REPO_ROOT, stdout=output, stderr=output,
                               text=True, preexec_fn=default_sigint)
    table = out / sw.TABLE_NAME
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not table.exists() or len(table.read_text().splitlines()) < lines):
        time.sleep(0.05)
    return process, path, out


@pytest.mark.slow
def test_a_killed_pool_sweep_loses_only_runs_in_flight(tmp_path):
    process, path, out = pool_sweep_with_rows(tmp_path, 4, subprocess.DEVNULL)
    table = out / sw.TABLE_NAME
    process.kill()
    process.wait()
    with open(table, newline="") as f:
        kept = list(csv.DictReader(f))
    assert 3 <= len(kept) < 10, "killed too late to test anything"
    resumed = sw.run_sweep(str(path), out=str(out), resume=True, workers=2)
    assert resumed.ran == 10 - len(kept)
    assert sorted(r["run"] for r in rows_of(out)) == list(range(10))


@pytest.mark.slow
def test_sigterm_stops_a_pool_sweep_as_ctrl_c_does_and_records_its_session(tmp_path):
    """`kill PID` ended the sweep with no word and no session in sweep.json (the report's wall
    times then covered only the earlier sessions)."""
    process, _, out = pool_sweep_with_rows(tmp_path, 3, subprocess.PIPE)
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130 and "interrupted" in stderr and "Traceback" not in stderr, stderr
    session = json.loads((out / sw.META_NAME).read_text())["sessions"][-1]
    assert session["interrupted"] is True and session["runs"] == len(rows_of(out)) >= 2


@pytest.mark.slow
def test_ctrl_c_stops_a_pool_sweep_with_exit_130_and_keeps_its_rows(tmp_path):
    process, _, out = pool_sweep_with_rows(tmp_path, 3, subprocess.PIPE)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    assert process.returncode == 130, stderr
    assert "interrupted" in stderr and "--resume" in stderr and "Traceback" not in stderr
    kept = rows_of(out)
    assert 2 <= len(kept) < 10 and all(r["interrupted"] is False for r in kept)
    assert f"passed {sum(r['success'] for r in kept)} of {len(kept)}" in stdout   # the report of what ran


def test_a_shipped_sweep_is_found_by_its_name_as_a_scenario_is():
    by_name = sw.read_sweep("rho_ablation")
    by_path = sw.read_sweep(str(REPO_ROOT / "runs" / "sweeps" / "rho_ablation.toml"))
    assert by_name.name == by_path.name == "rho_ablation" and by_name.axes == by_path.axes
    with pytest.raises(sw.SweepError, match=r"^nowhere: no such sweep file, nor a shipped sweep of that name \(.*rho_ablation"):
        sw.read_sweep("nowhere")
    with pytest.raises(sw.SweepError, match=r"^nowhere\.toml: no such file$"):
        sw.read_sweep("nowhere.toml")
