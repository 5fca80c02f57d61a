"""ciddp sweep report: Wilson intervals, success per axis value (random axes in bins), heat
maps, worst cases and their rerun commands, from a table written here (no runs)."""

import csv
import json

import pytest

from ciddp.controller import cli
from ciddp.controller import sweep as sw
from ciddp.controller.sweep import report
from samples import assert_one_line_error

SWEEP = """
scenario = "hop_in_place"
seeds = 2
samples = 4
success = ["hops >= 3"]
[[axis]]
name = "(rho, rho_sep)"
keys = ["model.rho", "model.rho_sep"]
values = [[0.0, 0.0], [0.1, 0.01]]
[[axis]]
key = "plant.friction"
uniform = [0.0, 1.0]
[[axis]]
key = "plant.mass_scale"
log_uniform = [0.5, 2.0]
[[axis]]
key = "plant.latency_steps"
integers = [0, 20]
"""


@pytest.mark.parametrize("passed, runs, low, high", [
    (5, 10, 0.2366, 0.7634), (0, 20, 0.0, 0.1611), (20, 20, 0.8389, 1.0), (0, 3, 0.0, 0.5615)])
def test_wilson_interval(passed, runs, low, high):
    lo, hi = report.wilson(passed, runs)
    assert lo == pytest.approx(low, abs=1e-4) and hi == pytest.approx(high, abs=1e-4)


def test_wilson_without_runs_is_none():
    assert report.wilson(0, 0) is None


def test_the_wilson_interval_holds_the_rate_at_all_or_none_passing():
    """At 0 / n and n / n rounding put a bound a hair inside the rate (203 such n below 400),
    and --plots then failed on a negative error bar."""
    for n in range(1, 400):
        for passed in (0, n):
            low, high = report.wilson(passed, n)
            assert low <= passed / n <= high, (passed, n, low, high)


def test_plots_of_groups_that_all_pass_or_all_fail(tmp_path, capsys):
    path = tmp_path / "study.toml"
    path.write_text(SWEEP)
    directory, _ = sw.prepare_directory(sw.read_sweep(path), str(tmp_path / "out"), resume=False)
    table = sw.RunTable(directory / sw.TABLE_NAME)
    for run in range(20):  # rho 0: all 10 fail; rho 0.1: all 10 pass
        rho = 0.0 if run < 10 else 0.1
        table.append(row(run, run % 2, rho, 0.5, 1.0, 0, rho > 0, **({} if rho else {"failed": "hops >= 3 [0 >= 3]"})))
    assert cli.main(["sweep", "report", str(directory), "--plots", str(tmp_path / "plots")]) == 0, capsys.readouterr()
    assert (tmp_path / "plots" / "success_rho_rho_sep.png").read_bytes()[:4] == b"\x89PNG"


def row(run, seed, rho, friction, mass, latency, success, **extra):
    base = {"run": run, "scenario_hash": f"sha256:{run:016x}", "seed": seed, "model.rho": rho,
            "model.rho_sep": rho / 10, "plant.friction": friction, "plant.mass_scale": mass,
            "plant.latency_steps": latency, "success": success, "failed": None, "margin": None,
            "conditions_failed": 0 if success else 1, "error": None, "wall_s": 1.0, "log": None,
            "overrides": json.dumps([f"model.rho={rho!r}", f"model.rho_sep={rho / 10!r}"]), "hops": 5,
            "condition_0": success}
    base.update(extra)
    return base


@pytest.fixture
def sweep_dir(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text(SWEEP)
    directory, meta = sw.prepare_directory(sw.read_sweep(path), str(tmp_path / "out"), resume=False)
    table = sw.RunTable(directory / sw.TABLE_NAME)
    rows = [
        row(0, 0, 0.0, 0.1, 0.6, 0, False, error="time limit: still running after 3 s", conditions_failed=None,
            condition_0=None),
        row(1, 0, 0.0, 0.5, 1.0, 10, False, failed="hops >= 3 [1 >= 3]", margin=-2.0, conditions_failed=2),
        row(2, 1, 0.0, 0.999, 1.9, 20, False, failed="hops >= 3 [0 >= 3]", margin=-3.0),
        row(3, 1, 0.0, 1.0, 0.5, 3, False, failed="hops >= 3 [2 >= 3]", margin=-1.0),
        row(4, 0, 0.1, 0.3, 1.2, 17, True),
        row(5, 1, 0.1, 0.7, 0.7, 8, True),
    ]
    for r in rows:
        table.append(r)
    return directory


def axis(result, name):
    return next(a for a in result["axes"] if a["name"] == name)


def test_success_per_axis_value_with_bins_for_random_axes(sweep_dir):
    result = report.build_report(sweep_dir)
    assert (result["runs"], result["passed"], result["errors"], result["timeouts"]) == (6, 2, 1, 1)
    assert result["conditions"] == [{"condition": "hops >= 3", "failed": 3}]   # the error is not counted
    rho = axis(result, "(rho, rho_sep)")["groups"]
    assert [(g["value"], g["runs"], g["passed"]) for g in rho] == [("(0.0, 0.0)", 4, 0), ("(0.1, 0.01)", 2, 2)]
    assert rho[0]["wilson95"][1] == pytest.approx(report.wilson(0, 4)[1])
    friction = axis(result, "plant.friction")["groups"]
    assert [g["value"] for g in friction] == ["[0, 0.2)", "[0.2, 0.4)", "[0.4, 0.6)", "[0.6, 0.8)", "[0.8, 1]"]
    assert [g["runs"] for g in friction] == [1, 1, 1, 1, 2]   # 1.0, the top of the range, is in the last bin
    mass = axis(result, "plant.mass_scale")["groups"]
    assert [g["value"] for g in mass] == ["[0.5, 0.66)", "[0.66, 0.871)", "[0.871, 1.15)", "[1.15, 1.52)",
                                          "[1.52, 2]"]     # equal ratios: log-uniform
    assert [g["runs"] for g in mass] == [2, 1, 1, 1, 1]
    latency = axis(result, "plant.latency_steps")["groups"]
    assert [(g["value"], g["runs"]) for g in latency] == [("0-3", 2), ("4-7", 0), ("8-11", 2), ("12-15", 0),
                                                          ("16-20", 2)]
    assert axis(result, "seed")["groups"][0] == {"value": "0", "runs": 3, "passed": 1, "rate": 1 / 3,
                                                 "wilson95": list(report.wilson(1, 3))}


def test_heat_map_over_two_axes(sweep_dir):
    result = report.build_report(sweep_dir, "(rho, rho_sep),seed")
    h = result["heatmap_shown"]
    assert (h["x"], h["y"], h["x_values"], h["y_values"]) == ("(rho, rho_sep)", "seed",
                                                              ["(0.0, 0.0)", "(0.1, 0.01)"], ["0", "1"])
    assert h["runs"] == [[2, 1], [2, 1]] and h["passed"] == [[0, 1], [0, 1]]
    assert h["rate"] == [[0.0, 1.0], [0.0, 1.0]]
    # every pair of the sweep's four axes
    assert len(result["heatmaps"]) == 6


def test_worst_cases_come_with_the_command_that_reruns_them(sweep_dir):
    worst = report.build_report(sweep_dir)["worst"]
    # errors first, then the most failed conditions, then the furthest from passing
    assert [w["run"] for w in worst] == [0, 1, 2, 3]
    assert worst[1]["command"] == "ciddp run hop_in_place --seed 0 --set model.rho=0.0 --set model.rho_sep=0.0"
    assert worst[0]["error"].startswith("time limit")
    assert worst[2]["varied"]["plant.friction"] == 0.999


def test_a_rerun_command_of_a_scenario_file_works_from_where_the_report_is_read(tmp_path, monkeypatch):
    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "mine.toml").write_text('extends = "hop_in_place"\n')
    (studies / "study.toml").write_text(SWEEP.replace('scenario = "hop_in_place"', 'scenario = "mine.toml"'))
    monkeypatch.chdir(studies)  # the sweep runs here: its base is "mine.toml" from here
    directory, _ = sw.prepare_directory(sw.read_sweep("study.toml"), str(tmp_path / "out"), resume=False)
    sw.RunTable(directory / sw.TABLE_NAME).append(row(0, 0, 0.0, 0.1, 0.6, 0, False, failed="hops >= 3 [1 >= 3]",
                                                      margin=-2.0))
    for here, expected in ((studies, "mine.toml"), (tmp_path, "studies/mine.toml"),
                           (tmp_path / "out", str(studies / "mine.toml"))):
        monkeypatch.chdir(here)
        command = report.build_report(directory)["worst"][0]["command"]
        assert command.startswith(f"ciddp run {expected} --seed 0"), (here, command)


def test_the_text_report_is_markdown_tables(sweep_dir):
    text = report.format_report(report.build_report(sweep_dir))
    assert "| (rho, rho_sep) | runs | passed | rate | Wilson 95 % |" in text
    assert "| (0.0, 0.0) | 4 | 0 | 0 % | 0-49 % |" in text
    assert "| (0.1, 0.01) | 2 | 2 | 100 % | 34-100 % |" in text
    assert "passed 2 of 6 (33 %, Wilson 95 % 10-70 %); 1 errors (1 time-outs)" in text
    assert "`ciddp run hop_in_place --seed 1 --set model.rho=0.0 --set model.rho_sep=0.0`" in text


def test_report_command_json_and_plots(sweep_dir, tmp_path, capsys):
    plots = tmp_path / "plots"
    assert cli.main(["sweep", "report", str(sweep_dir), "--json", "--plots", str(plots)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["runs"] == 6 and out["sweep"] == "study"
    written = sorted(p.name for p in plots.iterdir())
    assert "success_rho_rho_sep.png" in written and "heatmap_plant.friction__rho_rho_sep.png" in written
    assert len(written) == 5 + 6
    assert all((plots / name).read_bytes()[:4] == b"\x89PNG" for name in written)
    # a second time, into the same directory: refused, nothing overwritten
    code = cli.main(["sweep", "report", str(sweep_dir), "--plots", str(plots)])
    assert code == 2 and "already exists" in capsys.readouterr().err


def test_an_unknown_heatmap_axis_is_one_line(sweep_dir, capsys):
    assert cli.main(["sweep", "report", str(sweep_dir), "--heatmap", "seed,mass"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--heatmap mass: no such axis" in err


@pytest.mark.parametrize("given, message", [("plant.friction", "--heatmap plant.friction: one axis; expected two"),
                                            ("plant.friction,plant.friction",
                                             "--heatmap plant.friction,plant.friction: the same axis twice")])
def test_a_heatmap_of_one_axis_or_the_same_twice_is_one_line(sweep_dir, capsys, given, message):
    assert cli.main(["sweep", "report", str(sweep_dir), "--heatmap", given]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


# ----------------------------------------------------------------------------- records it cannot read
def edit_cell(directory, line: int, column: str, text: str) -> None:
    path = directory / sw.TABLE_NAME
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    lines[line - 1][lines[0].index(column)] = text
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(lines)


def edit_meta(directory, **changes) -> None:
    path = directory / sw.META_NAME
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def nan_row(directory):
    path = directory / sw.TABLE_NAME
    lines = path.read_bytes().split(b"\r\n")
    lines[2] = b",".join([b"nan"] * len(lines[0].split(b",")))
    path.write_bytes(b"\r\n".join(lines))


def not_utf8(directory):
    path = directory / sw.TABLE_NAME
    path.write_bytes(path.read_bytes().replace(b"time limit", b"time \xff", 1))


def extra_cell(directory):
    path = directory / sw.TABLE_NAME
    lines = path.read_bytes().split(b"\r\n")
    lines[1] += b",extra"
    path.write_bytes(b"\r\n".join(lines))


CORRUPT = {
    "nan row": (nan_row, ["runs.csv: line 3: column 'run'", "got 'nan'"]),
    "not utf-8": (not_utf8, ["runs.csv: line 2: not UTF-8"]),
    "extra cell": (extra_cell, ["runs.csv: line 2: 19 cells, but the header has 18 columns"]),
    "seed abc": (lambda d: edit_cell(d, 4, "seed", "abc"), ["runs.csv: line 4: column 'seed'", "got 'abc'"]),
    "no axes": (lambda d: (d / sw.META_NAME).write_text('{"format": "ciddp-sweep"}'),
                ["sweep.json: version: missing"]),
    "axes oops": (lambda d: edit_meta(d, axes="oops"), ["sweep.json: axes: expected a list, got a string"]),
    "version 99": (lambda d: edit_meta(d, version=99), ["sweep.json: version: 99", "reads version 1"]),
    "wall_s text": (lambda d: edit_meta(d, sessions=[{"runs": 3, "wall_s": "fast", "workers": 1}]),
                    ["sweep.json: sessions[0].wall_s: expected a number, got a string"]),
    "duplicated row": (lambda d: duplicate_row(d, 2), ["runs.csv: line 8: run 1 again (first on line 3)"]),
}


def duplicate_row(directory, line: int) -> None:
    """A row appended twice (by hand, or by two sweeps at once before the directory lock)."""
    path = directory / sw.TABLE_NAME
    lines = path.read_bytes().split(b"\r\n")
    path.write_bytes(b"\r\n".join(lines[:-1] + [lines[line], b""]))


@pytest.mark.parametrize("corrupt", CORRUPT)
def test_a_corrupt_record_is_one_line_for_report_and_resume(sweep_dir, capsys, corrupt):
    damage, words = CORRUPT[corrupt]
    damage(sweep_dir)
    code = cli.main(["sweep", "report", str(sweep_dir)])
    captured = capsys.readouterr()
    assert_one_line_error(code, captured.err, str(sweep_dir), *words)
    assert captured.out == ""

    def never_run(task):
        raise AssertionError("a run started")

    with pytest.raises(sw.SweepError) as caught:
        sw.run_sweep(str(sweep_dir.parent / "study.toml"), out=str(sweep_dir), resume=True, workers=1,
                     function=never_run)
    assert_one_line_error(2, str(caught.value), *words)


@pytest.mark.parametrize("line, column, text, words", [
    (3, "seed", "nan", ["line 3: column 'seed': expected an integer >= 0, got 'nan'"]),
    (3, "run", "nan", ["line 3: column 'run'"]),
    (3, "success", "nan", ["line 3: column 'success': expected True or False"]),
    (3, "success", "maybe", ["line 3: column 'success'", "got 'maybe'"]),
    (4, "model.rho", "nan", ["line 4: column 'model.rho', 'model.rho_sep': (nan, 0.0) is not a value of the axis "
                             "'(rho, rho_sep)'"]),
    (5, "plant.friction", "nan", ["line 5: column 'plant.friction': nan is not a value"]),
    (5, "plant.mass_scale", "", ["line 5: column 'plant.mass_scale': empty is not a value"]),
    (6, "plant.latency_steps", "3.5", ["line 6: column 'plant.latency_steps': 3.5 is not a value"]),
    (6, "plant.latency_steps", "21", ["line 6: column 'plant.latency_steps': 21 is not a value"]),
    (7, "overrides", "nan", ["line 7: column 'overrides': expected a JSON list"]),
])
def test_a_bad_value_is_one_line_naming_the_line_and_the_column_never_a_group(sweep_dir, capsys, line, column,
                                                                              text, words):
    edit_cell(sweep_dir, line, column, text)
    for argv in (["sweep", "report", str(sweep_dir)], ["sweep", "report", str(sweep_dir), "--json"]):
        code = cli.main(argv)
        captured = capsys.readouterr()
        assert_one_line_error(code, captured.err, f"{sweep_dir / sw.TABLE_NAME}: ", *words)
        assert captured.out == ""


@pytest.mark.parametrize("table, words", [
    ("missing", ["runs.csv: no such file: no run of this sweep has finished yet"]),
    ("empty", ["runs.csv: empty (not even a header): no run of this sweep has finished yet"]),
    ("header", ["runs.csv: a header and no row: no run of this sweep has finished yet"]),
    ("header and a cut row", ["runs.csv: a header and no row (line 2 is incomplete): no run of this sweep "
                              "has finished yet"]),
])
def test_a_table_without_a_row_is_one_line_saying_no_run_has_finished(sweep_dir, capsys, table, words):
    path = sweep_dir / sw.TABLE_NAME
    header, first, *_ = path.read_bytes().split(b"\r\n")
    kept = {"missing": None, "empty": b"", "header": header + b"\r\n",
            "header and a cut row": header + b"\r\n" + first[:30]}[table]
    path.unlink()
    if kept is not None:
        path.write_bytes(kept)
    code = cli.main(["sweep", "report", str(sweep_dir)])
    assert_one_line_error(code, capsys.readouterr().err, *words)


def test_axes_that_are_not_the_tables_columns_are_one_line(sweep_dir, capsys):
    edit_meta(sweep_dir, axes=[{"name": "zz", "keys": ["zz"], "kind": "values", "values": [[1]]}])
    code = cli.main(["sweep", "report", str(sweep_dir)])
    assert_one_line_error(code, capsys.readouterr().err, "runs.csv: line 1: no column 'zz'", "sweep.json")


def test_an_incomplete_last_row_is_left_out_and_the_report_says_so(sweep_dir, capsys):
    path = sweep_dir / sw.TABLE_NAME
    path.write_bytes(path.read_bytes()[:-30])     # the sweep killed while it wrote run 5's row
    assert cli.main(["sweep", "report", str(sweep_dir)]) == 0
    text = capsys.readouterr().out
    assert "## study: 5 runs of hop_in_place" in text
    assert f"not counted: line 7 of {path}, incomplete" in text and "--resume runs it again" in text
    assert cli.main(["sweep", "report", str(sweep_dir), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["runs"], out["incomplete_line"]) == (5, 7)


def test_the_json_report_is_strict_json(sweep_dir, capsys):
    edit_meta(sweep_dir, sessions=[{"backend": "serial", "workers": 1, "runs": 6, "wall_s": float("nan")}])
    assert cli.main(["sweep", "report", str(sweep_dir), "--json"]) == 0

    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    out = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert out["sessions"][0]["wall_s"] is None


def test_plots_that_cannot_be_made_are_one_line_before_the_report(sweep_dir, tmp_path, capsys):
    (tmp_path / "afile").write_text("mine")
    code = cli.main(["sweep", "report", str(sweep_dir), "--plots", str(tmp_path / "afile" / "sub")])
    captured = capsys.readouterr()
    assert_one_line_error(code, captured.err, "--plots", "afile is a file")
    assert captured.out == "" and (tmp_path / "afile").read_text() == "mine"


def test_a_categorical_map_shows_the_most_common_value_per_cell_with_a_legend(tmp_path, capsys):
    path = tmp_path / "study.toml"
    path.write_text(SWEEP)
    directory, _ = sw.prepare_directory(sw.read_sweep(path), str(tmp_path / "out"), resume=False)
    table = sw.RunTable(directory / sw.TABLE_NAME)
    # (rho, seed) cells: rho 0 seed 0: pronk, pronk, bound -> pronk 2/3; rho 0 seed 1: bound;
    # rho 0.1 seed 0: a tie of pronk and other -> pronk (more runs overall); rho 0.1 seed 1: an error (no pattern)
    cells = [(0.0, 0, "pronk"), (0.0, 0, "pronk"), (0.0, 0, "bound"), (0.0, 1, "bound"),
             (0.1, 0, "other"), (0.1, 0, "pronk"), (0.1, 1, None)]
    for run, (rho, seed, pattern) in enumerate(cells):
        table.append(row(run, seed, rho, 0.5, 1.0, 0, pattern == "pronk", **{"gait.pattern": pattern}))
    result = report.build_report(directory, "(rho, rho_sep),seed", key="gait.pattern")
    c = result["categorical"]
    assert c["y_values"] == ["0", "1"] and c["x_values"] == ["(0.0, 0.0)", "(0.1, 0.01)"]
    assert c["mode"] == [["pronk", "pronk"], ["bound", report.MISSING]]
    assert c["mode_runs"] == [[2, 1], [1, 1]] and c["runs"] == [[3, 2], [1, 1]]
    assert c["legend"] == [{"value": "pronk", "runs": 3}, {"value": "bound", "runs": 2},
                           {"value": "-", "runs": 1}, {"value": "other", "runs": 1}]
    text = report.format_report(result)
    assert "| 0 | pronk 2/3 | pronk 1/2 |" in text and "legend (gait.pattern, runs): pronk 3, bound 2, - 1, other 1" in text
    plots = tmp_path / "plots"
    assert cli.main(["sweep", "report", str(directory), "--heatmap", "(rho, rho_sep),seed", "--key", "gait.pattern",
                     "--plots", str(plots)]) == 0
    assert (plots / "map_gait.pattern__seed__rho_rho_sep.png").read_bytes()[:4] == b"\x89PNG"
    capsys.readouterr()
    assert cli.main(["sweep", "report", str(directory), "--key", "gait.patern"]) == 2
    assert "--key gait.patern: no such column" in capsys.readouterr().err
