"""ciddp.controller.log: a run written to .rrd reads back bit for bit; broken files fail in one line."""

import collections
import hashlib
import json
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

import ciddp.controller.log as log
from ciddp.controller.log import (FLUSH_EVERY_S, PLAN_EVERY_S, LogError, RunLogger, read_run, reader, run_versions,
                                  writer)
from ciddp.controller.scenario import load_scenario, read_files, scenario_from_dict, scenario_to_dict
from ciddp.controller.trace import MPC_FIELDS, PLANT_FIELDS, Trace

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = {"hopper": "hop_in_place", "cartpole": "cartpole_swingup", "quadruped": "quadruped_stand"}
SHAPES = {"hopper": (8, 2, 50, 0.001, 0.005, 1), "cartpole": (4, 1, 100, 0.001, 0.01, 0),
          "quadruped": (14, 4, 40, 0.001, 0.01, 2)}


def fill(trace: Trace, n_plant: int, seed: int = 0, hard_values: bool = True) -> Trace:
    """Append n_plant plant rows and an MPC row every mpc_dt/plant_dt rows, calling nothing else.

    Random float64s use the full mantissa; `hard_values` plants NaN, +-inf,
    -0.0 and subnormals, which a lossy path (float32, text) would not keep."""
    rng = np.random.default_rng(seed)
    nx, nu, N, K = trace.nx, trace.nu, trace.horizon, trace.n_contacts
    every = int(round(trace.mpc_dt / trace.plant_dt))
    for i in range(n_plant):
        t = i * trace.plant_dt
        if i % every == 0:
            trace.append_mpc(t, rng.normal() * 1e3, int(rng.integers(0, 200)), rng.random(),
                             10.0 ** rng.uniform(-6, 10), rng.exponential(), rng.random() < 0.1,
                             t / 7.3, rng.normal(size=(N + 1, nx)), rng.normal(size=(N, nu)),
                             rng.normal(size=(N, K, 2)))
        trace.append_plant(t, rng.normal(size=nx), rng.normal(size=nu), rng.normal(size=(K, 2)),
                           rng.normal(size=K), rng.normal(size=nx))
    if hard_values and trace.n_plant > 3 and trace.n_mpc > 1:
        trace.x[1, :4] = [np.nan, np.inf, -np.inf, -0.0]
        trace.x[2, 0] = 5e-324                      # the smallest subnormal
        if K:
            trace.contact_height[3, 0] = np.inf
        trace.X_plan[1, 0, 0] = np.nextafter(1.0, 2.0)
    return trace


def new_trace(robot: str, capacity: int = 16) -> Trace:
    nx, nu, N, plant_dt, mpc_dt, K = SHAPES[robot]
    # A small capacity makes the trace grow while logging: views must stay right.
    return Trace(nx, nu, N, plant_dt, mpc_dt, n_contacts=K, capacity_plant=capacity, capacity_mpc=capacity)


def assert_same_trace(a: Trace, b: Trace, n_plant=None, n_mpc=None) -> None:
    """b holds exactly a's first n_plant / n_mpc rows: same dtype, shape and bits."""
    n_plant = a.n_plant if n_plant is None else n_plant
    n_mpc = a.n_mpc if n_mpc is None else n_mpc
    assert (b.n_plant, b.n_mpc) == (n_plant, n_mpc)
    assert (b.nx, b.nu, b.horizon, b.plant_dt, b.mpc_dt) == (a.nx, a.nu, a.horizon, a.plant_dt, a.mpc_dt)
    for field, n in [(f, n_plant) for f in PLANT_FIELDS] + [(f, n_mpc) for f in MPC_FIELDS]:
        want, got = getattr(a, field)[:n], getattr(b, field)
        assert got.dtype == want.dtype, field
        assert got.shape == want.shape, field
        assert got.tobytes() == want.tobytes(), f"{field} differs"


def log_run(path, trace, scenario, close=True, summary=None):
    """What the MPC loop does: start, update after every MPC row, close."""
    logger = RunLogger(path, scenario=scenario_to_dict(scenario), files=read_files(scenario))
    replay = Trace(trace.nx, trace.nu, trace.horizon, trace.plant_dt, trace.mpc_dt, n_contacts=trace.n_contacts,
                   capacity_plant=4, capacity_mpc=4)
    replay.planner_build = trace.planner_build
    logger.start(replay)
    j = 0
    for i in range(trace.n_plant):
        while j < trace.n_mpc and trace.mpc_t[j] <= trace.t[i]:
            replay.append_mpc(*(getattr(trace, f)[j] for f in MPC_FIELDS))
            logger.update(replay, float(trace.mpc_t[j]))
            j += 1
        replay.append_plant(*(getattr(trace, f)[i] for f in PLANT_FIELDS))
    if close:
        logger.close(replay)
    if summary is not None:
        logger.write_summary(summary)
    return logger, replay


@pytest.mark.parametrize("robot", ["hopper", "cartpole"])
def test_round_trip_is_bit_exact(tmp_path, robot):
    scenario = load_scenario(SCENARIOS[robot])
    trace = fill(new_trace(robot), 1234, seed=1)
    trace.planner_build = "cc 1.0 -O3 on Some CPU"
    path = tmp_path / "run.rrd"
    log_run(path, trace, scenario)

    run = read_run(path)
    assert_same_trace(trace, run.trace)
    assert run.scenario_dict == json.loads(json.dumps(scenario_to_dict(scenario)))
    assert scenario_from_dict(run.scenario_dict) == scenario
    assert run.versions == run_versions(read_files(scenario), "cc 1.0 -O3 on Some CPU")
    mjcf = REPO / "mjcf" / f"{robot}.xml"
    assert run.versions["mjcf"] == f"{mjcf} sha256:{hashlib.sha256(mjcf.read_bytes()).hexdigest()[:16]}"
    assert run.versions["robot_file"].startswith(str(REPO / "planner" / "robots" / f"{robot}.py") + " sha256:")
    assert run.trace.planner_build == "cc 1.0 -O3 on Some CPU"
    assert run.versions["rerun-sdk"] == rr.__version__
    assert run.robot == robot and run.header["seed"] == scenario.seed
    assert run.complete and not run.interrupted and run.summary is None


def test_git_commit_only_from_the_top_of_a_checkout(tmp_path):
    """An installed ciddp inside a user's own git project records no commit, not the project's."""
    project = tmp_path / "project"
    (project / "site-packages").mkdir(parents=True)
    git = ["git", "-C", str(project), "-c", "user.name=u", "-c", "user.email=u@example.org"]
    subprocess.run(git + ["init", "-q"], check=True)
    subprocess.run(git + ["commit", "-q", "--allow-empty", "-m", "the user's commit"], check=True)
    commit = subprocess.run(git + ["rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()
    assert log.GitDescribe(project).result() == commit          # the top of the checkout: its commit
    assert log.GitDescribe(project / "site-packages").result() is None  # a folder inside it: none


def test_summary_and_interrupted_flag_are_kept(tmp_path):
    trace = fill(new_trace("hopper"), 200)
    trace.interrupted = True  # what the run does on Ctrl-C, before close()
    summary = {"hops": 3, "apex": [0.5123456789012345, float("inf")], "rtf": None}
    path = tmp_path / "run.rrd"
    logger = RunLogger(path, scenario=scenario_to_dict(load_scenario("hop_in_place")))
    logger.start(trace)
    logger.close(trace)
    logger.write_summary(summary)  # after close(): the run summarises last

    run = read_run(path)
    assert run.summary == summary
    assert run.complete and run.interrupted and run.trace.interrupted
    assert_same_trace(trace, run.trace)


def test_empty_run_reads_back_empty(tmp_path):
    trace = new_trace("hopper")
    path = tmp_path / "run.rrd"
    logger = RunLogger(path, scenario=scenario_to_dict(load_scenario("hop_in_place")))
    logger.start(trace)
    logger.close(trace)
    run = read_run(path)
    assert run.trace.n_plant == 0 and run.trace.n_mpc == 0
    assert run.trace.X_plan.shape == (0, 51, 8)


def test_update_sends_only_every_flush_interval_of_simulated_time(tmp_path):
    steps = int(round(2.5 * FLUSH_EVERY_S / 0.001))   # two and a half flush intervals of 1 ms steps
    trace = fill(new_trace("hopper"), steps, hard_values=False)
    path = tmp_path / "run.rrd"
    logger = RunLogger(path, scenario=scenario_to_dict(load_scenario("hop_in_place")))
    live = new_trace("hopper")
    logger.start(live)
    sent_at = []
    for i in range(trace.n_plant):
        if i % 5 == 0:
            live.append_mpc(*(getattr(trace, f)[i // 5] for f in MPC_FIELDS))
            before = logger._sent_plant
            logger.update(live, float(trace.t[i]))
            if logger._sent_plant != before:
                sent_at.append(float(trace.t[i]))
        live.append_plant(*(getattr(trace, f)[i] for f in PLANT_FIELDS))
    assert sent_at == pytest.approx([FLUSH_EVERY_S, 2 * FLUSH_EVERY_S])
    # Not closed: the file holds what the first send sent for sure (the second waited for it to be on
    # disk), what the second sent most likely, nothing after it. The second send's raw/plant and
    # raw/mpc are separate chunks, still being written: either may be on disk without the other.
    # With the second send's plant rows on disk and its MPC rows not, the reader keeps the plant rows
    # the first send's MPC rows reach (their last covers 5 more plant steps).
    run = read_run(path)
    per_send = int(round(FLUSH_EVERY_S / 0.001))
    first_mpc = per_send // 5 + 1
    assert (run.trace.n_plant, run.trace.n_mpc) in {(per_send, first_mpc), (5 * first_mpc, first_mpc),
                                                    (2 * per_send, 2 * per_send // 5 + 1)}
    assert_same_trace(trace, run.trace, n_plant=run.trace.n_plant, n_mpc=run.trace.n_mpc)
    assert not run.complete and run.interrupted


KILLED_RUN = """
import os, signal, sys
sys.path.insert(0, {repo!r})
sys.path.insert(0, {tests!r})
from test_log import fill, new_trace
from ciddp.controller.log import RunLogger
from ciddp.controller.scenario import load_scenario, scenario_to_dict
from ciddp.controller.trace import MPC_FIELDS, PLANT_FIELDS
full = fill(new_trace("hopper"), 2500, seed=7)
live = new_trace("hopper")
logger = RunLogger({path!r}, scenario=scenario_to_dict(load_scenario("hop_in_place")))
logger.start(live)
for i in range(full.n_plant):
    if i % 5 == 0:
        live.append_mpc(*(getattr(full, f)[i // 5] for f in MPC_FIELDS))
        logger.update(live, float(full.t[i]))
    live.append_plant(*(getattr(full, f)[i] for f in PLANT_FIELDS))
# Flushes at t = 1.0 and 2.0 s (FLUSH_EVERY_S): the second waited until the first was on disk, then
# started writing without waiting; rows after it were never sent. Die without any cleanup.
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_killed_run_keeps_its_log_up_to_its_last_flush_but_one(tmp_path):
    path = tmp_path / "killed.rrd"
    script = KILLED_RUN.format(repo=str(REPO), tests=str(REPO / "tests"), path=str(path))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -9, proc.stderr

    run = read_run(path)
    full = fill(new_trace("hopper"), 2500, seed=7)
    # The flush at 1 s is on disk for sure, the one at 2 s likely. A kill can land between a
    # flush's plant and MPC sends, so each table is a whole prefix at a flush, on its own.
    n_plant, n_mpc = run.trace.n_plant, run.trace.n_mpc
    # Read to the time both reach: (1000, 201) or (2000, 401) at a flush; with the MPC rows of
    # the later flush on disk and not yet its plant rows, those two; the other way, the plant
    # rows the last update governed (1005).
    assert (n_plant, n_mpc) in ((1000, 201), (2000, 401), (1005, 201)), (n_plant, n_mpc)
    assert_same_trace(full, run.trace, n_plant=n_plant, n_mpc=n_mpc)
    assert not run.complete and run.interrupted and run.summary is None


def test_a_log_never_closed_is_read_to_the_time_its_plant_and_mpc_rows_both_reach(tmp_path):
    """A kill between a flush's plant and MPC sends left rows of one rate beyond the other's: replay
    counted 601 updates over 4 s of plant steps (800 would be 4 s)."""
    full = fill(new_trace("hopper"), 1500, seed=3)
    path = tmp_path / "cut.rrd"
    logger = RunLogger(path, scenario=scenario_to_dict(load_scenario("hop_in_place")))
    partial = Trace(full.nx, full.nu, full.horizon, full.plant_dt, full.mpc_dt, n_contacts=full.n_contacts)
    logger.start(partial)
    for i in range(1500):   # every plant row, but the MPC rows only to t = 0.6 s
        if i % 5 == 0 and i < 600:
            partial.append_mpc(*(getattr(full, f)[i // 5] for f in MPC_FIELDS))
        partial.append_plant(*(getattr(full, f)[i] for f in PLANT_FIELDS))
    logger.flush(partial)
    run = read_run(path)
    assert (run.trace.n_plant, run.trace.n_mpc) == (600, 120)   # the last update (t = 0.595 s) governs to 0.6 s
    assert_same_trace(full, run.trace, n_plant=600, n_mpc=120)
    assert run.note == ("the log was never closed (the run was killed, or its disk filled): read to t = 0.600 s, "
                        "where its plant and MPC rows both reach (900 plant rows and 0 MPC rows beyond it dropped)")


def test_ctrl_c_in_the_middle_of_a_send_loses_nothing(tmp_path, monkeypatch):
    """Ctrl-C lands inside update(); the run then calls close(), which must neither lose nor repeat rows."""
    trace = fill(new_trace("hopper"), 800)
    path = tmp_path / "run.rrd"
    logger = RunLogger(path, scenario=scenario_to_dict(load_scenario("hop_in_place")))
    logger.start(trace)
    real_send = writer.send_scalars

    def interrupted_send(*args):
        monkeypatch.setattr(writer, "send_scalars", real_send)  # only the first call is hit
        raise KeyboardInterrupt
    monkeypatch.setattr(writer, "send_scalars", interrupted_send)
    with pytest.raises(KeyboardInterrupt):
        logger.update(trace, FLUSH_EVERY_S)
    trace.interrupted = True
    logger.close(trace)
    run = read_run(path)
    assert_same_trace(trace, run.trace)
    assert run.complete and run.interrupted


def test_a_log_with_missing_rows_is_corrupt(tmp_path):
    trace = fill(new_trace("hopper"), 100)
    path = tmp_path / "gap.rrd"
    logger = RunLogger(path, scenario=scenario_to_dict(load_scenario("hop_in_place")))
    logger.start(trace)
    logger._sent_plant = 10  # as if rows 0..9 had been lost
    logger.close(trace)
    assert "rows missing" in one_line_error(path)


def test_never_overwrites_an_existing_file(tmp_path):
    path = tmp_path / "run.rrd"
    path.write_bytes(b"an earlier run")
    with pytest.raises(LogError, match="already exists"):
        RunLogger(path, scenario=scenario_to_dict(load_scenario("hop_in_place"))).start(new_trace("hopper"))
    assert path.read_bytes() == b"an earlier run"


def test_creates_missing_output_directories(tmp_path):
    path = tmp_path / "runs" / "out" / "run.rrd"
    trace = fill(new_trace("cartpole"), 50)
    log_run(path, trace, load_scenario("cartpole_swingup"))
    assert_same_trace(trace, read_run(path).trace)


def one_line_error(path) -> str:
    with pytest.raises(LogError) as info:
        read_run(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


def test_missing_file_and_a_directory(tmp_path):
    assert "no such file" in one_line_error(tmp_path / "nothing.rrd")
    assert "is a directory" in one_line_error(tmp_path)


@pytest.mark.parametrize("keep", [0.3, 0.6, 0.9])
def test_a_file_cut_mid_chunk_is_read_up_to_its_last_complete_chunk(tmp_path, keep):
    """A copy stopped early or a full disk: every complete chunk is kept, and the note says so."""
    path = tmp_path / "run.rrd"
    full = fill(new_trace("hopper"), 1500)
    log_run(path, full, load_scenario("hop_in_place"))
    data = path.read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: int(len(data) * keep)])

    run = read_run(cut)
    assert 0 < run.trace.n_plant and run.trace.n_plant + run.trace.n_mpc < full.n_plant + full.n_mpc
    assert_same_trace(full, run.trace, n_plant=run.trace.n_plant, n_mpc=run.trace.n_mpc)
    assert run.note is not None and "truncated in the middle of a chunk" in run.note and str(cut) in run.note
    assert not run.complete and run.interrupted  # meta/status comes last: it is cut off
    assert read_run(path).note is None


def test_a_file_that_grows_while_it_is_read_is_read_whole(tmp_path, monkeypatch):
    """A run still writing its log: the first read meets a message cut at the end of the file, and by the
    time the reader looks for the last complete message the writer has finished it."""
    path = tmp_path / "run.rrd"
    full = fill(new_trace("hopper"), 1500)
    log_run(path, full, load_scenario("hop_in_place"))
    data = path.read_bytes()[: reader._complete_prefix(path)]  # every message, without the end marker and footer
    path.write_bytes(data[: len(data) // 2])
    path.write_bytes(data[: reader._complete_prefix(path)])  # whole messages only: nothing is cut when it is first looked at
    read_chunks = reader._read_chunks

    def cut_then_grown(file, shown):
        if file == path and len(path.read_bytes()) < len(data):
            error = RuntimeError("Failed to decode frame: message payload exceeds file size")
            path.write_bytes(data)  # the writer catches up before the reader looks again
            raise error
        return read_chunks(file, shown)

    monkeypatch.setattr(reader, "_read_chunks", cut_then_grown)
    run = read_run(path)
    assert run.note is not None and "grew while it was read" in run.note
    assert_same_trace(full, run.trace, n_plant=full.n_plant, n_mpc=full.n_mpc)


def test_a_file_cut_in_its_footer_loses_nothing(tmp_path):
    path = tmp_path / "run.rrd"
    full = fill(new_trace("hopper"), 600)
    log_run(path, full, load_scenario("hop_in_place"))
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(path.read_bytes()[:-10])
    run = read_run(cut)
    assert_same_trace(full, run.trace)
    assert run.complete  # rerun reads a file without its footer (index) by a whole-file scan


def test_a_file_cut_inside_its_first_message_is_one_line(tmp_path):
    path = tmp_path / "run.rrd"
    log_run(path, fill(new_trace("hopper"), 100), load_scenario("hop_in_place"))
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(path.read_bytes()[:40])
    assert "truncated or corrupt" in one_line_error(cut)


def test_garbage_and_empty_files(tmp_path):
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(np.random.default_rng(0).bytes(4000))
    assert "truncated or corrupt" in one_line_error(junk)
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    assert "truncated or corrupt" in one_line_error(empty)


def plain_rerun_file(path, application_id):
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.save(path)
    rec.log("points", rr.Points3D([[0, 0, 0], [1, 1, 1]]))
    rec.send_columns("plant/q/x", indexes=[rr.TimeColumn("sim_time", duration=[0.0, 0.1])],
                     columns=rr.Scalars.columns(scalars=[1.0, 2.0]))
    rec.flush()
    rec.disconnect()


def test_rrd_not_made_by_ciddp(tmp_path):
    path = tmp_path / "other.rrd"
    plain_rerun_file(path, "someone_else")
    message = one_line_error(path)
    assert "not a ciddp log" in message and "someone_else" in message


def test_rrd_with_our_application_id_but_no_header(tmp_path):
    path = tmp_path / "impostor.rrd"
    plain_rerun_file(path, "ciddp")
    assert "not a ciddp log" in one_line_error(path)


def test_viewer_data_matches_the_trace(tmp_path):
    """The series a person sees are the trace's numbers, on the right timelines; a blueprint is there."""
    trace = fill(new_trace("hopper"), 700, hard_values=False)
    path = tmp_path / "run.rrd"
    log_run(path, trace, load_scenario("hop_in_place"))
    reader = RrdReader(path)
    assert reader.blueprints(), "no blueprint in the file"
    seen = {}
    for chunk in reader.stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        part = seen.setdefault(chunk.entity_path, {"times": [], "values": []})
        part["times"].append(batch.column("sim_time").cast("int64").to_numpy())
        for name in ("Scalars:scalars", "Boxes3D:centers", "Points3D:positions"):
            if name in batch.schema.names:
                column = batch.column(name)
                while hasattr(column, "flatten"):  # lists of (fixed-size lists of) numbers
                    column = column.flatten()
                part["values"].append(column.to_numpy())

    def values(entity, width):
        return np.concatenate(seen[entity]["values"]).reshape(-1, width)

    q = values("/plant/q", 4)
    assert q.tobytes() == trace.x[:, :4].tobytes()          # every joint, float64, every step
    assert values("/plant/ref/qd", 4).tobytes() == trace.x_ref[:, 4:].tobytes()
    assert values("/plant/force", 2).tobytes() == trace.force[:, 0, :].tobytes()
    t_ns = np.concatenate(seen["/plant/q"]["times"])
    assert np.array_equal(t_ns, np.round(trace.t * 1e9).astype(np.int64))
    solver = values("/planner/solver", len(log.SOLVER_SERIES))
    assert np.array_equal(solver[:, log.SOLVER_SERIES.index("failed_total")], np.cumsum(trace.failed))
    assert solver[:, log.SOLVER_SERIES.index("alpha")].tobytes() == trace.alpha.tobytes()
    assert values("/planner/impulse", 2).tobytes() == trace.impulse_plan[:, 0, 0, :].tobytes()
    # The 3D scene at 10 ms: 700 plant steps of 1 ms -> 70 frames; the box is the base.
    rows = np.arange(0, 700, 10)
    base = load_scenario("hop_in_place").robot_spec.points_along(trace.x[rows, :4])["base"]
    box = values("/world/robot/boxes", 3)
    assert np.allclose(box[:, [0, 2]], base, atol=1e-6) and np.all(box[:, 1] == 0)
    # The plans at PLAN_EVERY_S: 140 MPC updates over 0.7 s -> 7 drawn; raw/mpc keeps all 140.
    assert sum(len(t) for t in seen["/world/plan"]["times"]) == round(0.7 / PLAN_EVERY_S)
    assert read_run(path).trace.n_mpc == trace.n_mpc == 140
    for entity in ("/plant/qd", "/plant/ref/q", "/plant/u", "/plant/contact_height", "/planner/solve_ms",
                   "/planner/cost", "/world/robot/links", "/world/robot/contacts", "/world/robot/forces",
                   "/world/reference"):
        assert entity in seen, entity


def test_sends_per_flush_do_not_grow_with_the_robot(tmp_path, monkeypatch):
    """One send_columns per entity and flush: the cost of logging is a few dozen sends per
    FLUSH_EVERY_S, whatever the number of joints, contacts and plan points."""
    sent = []
    real = rr.RecordingStream.send_columns

    def counting(self, entity, *args, **kwargs):
        sent.append(entity)
        return real(self, entity, *args, **kwargs)
    monkeypatch.setattr(rr.RecordingStream, "send_columns", counting)
    flushes = round(2.0 / FLUSH_EVERY_S)   # 2 s of steps: an update's flush every FLUSH_EVERY_S before the end, close()
    for robot in ("hopper", "quadruped"):      # 4 joints and 1 contact; 7 joints and 2 contacts
        sent.clear()
        trace = fill(new_trace(robot), 2000, hard_values=False)
        log_run(tmp_path / f"{robot}.rrd", trace, load_scenario(SCENARIOS[robot]))
        per_entity = collections.Counter(sent)
        assert len(per_entity) <= 25 and set(per_entity.values()) == {flushes}, (robot, per_entity)


@pytest.mark.parametrize("header, words", [
    (["a", "list"], "a JSON list"),
    ({"format": "ciddp-log", "format_version": 2}, "no 'robot'"),
    ("drop nx", "no 'nx'"),
    ("nx as text", "nx: expected a count"),
    ("dt negative", "plant_dt: expected a positive number"),
    ("names short", "state_names"),
])
def test_a_malformed_header_is_one_line(tmp_path, monkeypatch, header, words):
    real = writer._header

    def bad_header(trace, scenario_dict, drawing):
        good = real(trace, scenario_dict, drawing)
        if header == "drop nx":
            del good["nx"]
            return good
        if header == "nx as text":
            return dict(good, nx="8")
        if header == "dt negative":
            return dict(good, plant_dt=-0.001)
        if header == "names short":
            return dict(good, state_names=good["state_names"][:3])
        return header
    monkeypatch.setattr(writer, "_header", bad_header)
    path = tmp_path / "bad.rrd"
    log_run(path, fill(new_trace("hopper"), 50), load_scenario("hop_in_place"))
    message = one_line_error(path)
    assert "meta/ciddp" in message and words in message, message


def test_a_malformed_status_is_one_line(tmp_path, monkeypatch):
    path = tmp_path / "bad.rrd"
    logger, _ = log_run(path, fill(new_trace("hopper"), 50), load_scenario("hop_in_place"), close=False)
    logger._log_json("meta/status", ["not", "an", "object"])
    logger._rec.flush()
    assert "meta/status" in one_line_error(path)


def test_serving_uses_rerun_sink_names_that_are_not_deprecated():
    """rerun 0.47 deprecates GrpcServerSink (an alias of RelayServerSink): reaching for it warns,
    which is an error here. The class name alone cannot tell the two apart."""
    import warnings

    from ciddp.controller.log import live
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        live._relay_server_sink(bind_ip="127.0.0.1", port=0)
    assert not [w for w in caught if issubclass(w.category, DeprecationWarning)], [str(w.message) for w in caught]


def test_hand_built_columns_have_the_arrow_types_of_rerun_s_own_archetypes(tmp_path, monkeypatch):
    """Every viewer column controller/log/ builds by hand has the arrow type rerun's SDK gives the same
    archetype field for the same values. The viewer draws only the types it expects: a strip list
    typed with nullable points was drawn as nothing at all (issue 22), with a warning only in its
    console, while the file read back the same."""
    sent = []
    monkeypatch.setattr(rr.RecordingStream, "send_columns",
                        lambda self, entity, indexes, columns: sent.extend((entity, c) for c in columns))
    for robot in ("hopper", "quadruped"):  # between them every archetype (the quadruped has no boxes)
        log_run(tmp_path / f"{robot}.rrd", fill(new_trace(robot), 300, hard_values=False),
                load_scenario(SCENARIOS[robot]))
    checked = set()
    for entity, column in sent:
        descriptor = column.component_descriptor()
        if descriptor.archetype is None:
            continue  # raw:<field>: ours alone, read back by read_run, never drawn
        archetype, field = descriptor.component.split(":")
        assert descriptor.archetype == f"rerun.archetypes.{archetype}", entity
        values = column.as_arrow_array().flatten().to_pylist()  # the column's rows, one batch
        sdk = getattr(rr, archetype).columns(**{field: values})
        [theirs] = [c for c in sdk if c.component_descriptor().component == descriptor.component]
        assert column.as_arrow_array().type == theirs.as_arrow_array().type, f"{entity} {descriptor.component}"
        assert descriptor == theirs.component_descriptor(), entity
        checked.add(descriptor.component)
    assert checked == {"Scalars:scalars", "LineStrips3D:strips", "Boxes3D:centers", "Points3D:positions",
                       "Arrows3D:origins", "Arrows3D:vectors"}


def test_the_3d_view_s_first_camera_frames_every_robot_at_its_standing_pose():
    """The blueprint's eye, from the robot file's drawing (never its name): every named point of the
    standing pose well inside the view, and the robot large in it. The viewer's own framing of the
    whole scene (a 10 m ground) left the hopper a few pixels tall."""
    from ciddp.planner import robots
    for name in robots.names():
        robot = robots.load(name)
        drawing = log.Drawing(robot)
        eye = drawing.eye()
        position = np.array(eye.position.as_arrow_array().to_pylist()[0])
        target = np.array(eye.look_target.as_arrow_array().to_pylist()[0])
        rays = drawing._world(np.asarray(robot.standing, dtype=np.float64)[None])[0] - position
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        axis = (target - position) / np.linalg.norm(target - position)
        off_axis = np.degrees(np.arccos(np.clip(rays @ axis, -1, 1)))
        span = np.degrees(np.arccos(np.clip(rays @ rays.T, -1, 1))).max()
        assert off_axis.max() < 25, f"{name}: a point {off_axis.max():.0f} deg off the view's axis"
        assert span > 10, f"{name}: the robot spans only {span:.1f} deg of the view"


def test_the_browser_link_opens_the_served_run():
    """--serve's link: the web viewer at --url's host and --web-port, its url query the gRPC URL
    (the plain page is rerun's welcome screen); an IPv6 host bracketed."""
    live = log.LiveViewer("serve", "rerun+http://127.0.0.1:9876/proxy")
    assert live.browser_link() == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"
    live = log.LiveViewer("serve", "rerun+http://[::1]:9877/proxy", web_port=9091)
    assert live.browser_link() == "http://[::1]:9091/?url=rerun%2Bhttp%3A%2F%2F%5B%3A%3A1%5D%3A9877%2Fproxy"
    with pytest.raises(LogError, match=r"--web-port 0: expected a port in \[1, 65535\]"):
        log.LiveViewer("serve", "rerun+http://127.0.0.1:9876/proxy", web_port=0)


def test_the_3d_view_draws_go2_s_four_legs_and_an_arrow_on_each_foot():
    """go2's drawing, derived from its MJCF's geoms (planner.mjcf_robot): per leg three links (hip,
    thigh, calf) in one chain from the trunk down to its foot, and the force arrows at the feet."""
    from ciddp.controller.world import FORCE_ARROW_M_PER_N, force_vectors
    from ciddp.planner import robots
    robot = robots.load("go2")
    drawing = log.Drawing(robot)
    world = drawing._world(np.asarray(robot.standing, dtype=np.float64)[None])[0]
    index = {name: k for k, name in enumerate(robot.point_names)}
    links = robot.drawing.links
    assert len(links) == 12 and [name for name, _ in robot.drawing.boxes] == ["trunk"]
    for k, contact in enumerate(robot.contacts):
        leg = [link for link in links if link[0].startswith(contact.name + "_")]
        assert len(leg) == 3, contact.name
        ends = [(world[index[a]], world[index[b]]) for a, b in leg]
        for (_, end), (start, _) in zip(ends, ends[1:]):
            assert np.linalg.norm(end - start) < 1e-9   # one chain: each link starts where the last ended
        foot = world[drawing._contact_points[k]]
        assert np.linalg.norm(ends[-1][1] - foot) < 0.05   # the calf's end, just above the foot's contact point
    force = np.tile([40.0, 1.0, -2.0], (1, 4, 1))
    arrows = force_vectors(force)[0] * FORCE_ARROW_M_PER_N
    assert arrows.shape == (4, 3) and np.allclose(arrows[:, 2], 0.2) and np.allclose(arrows[:, 1], -0.01)
