"""ciddp.controller.replay and controller.render on synthetic logged runs (no planner needed)."""

import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from ciddp.controller.log import RunLogger, read_run
from ciddp.controller.replay import changed_versions, first_difference, replay_main
from ciddp.controller.scenario import load_scenario, read_files, scenario_to_dict
from ciddp.controller.summary import format_summary, summarize
from ciddp.controller.trace import Trace

HOPPER = load_scenario("hop_in_place")
CARTPOLE = load_scenario("cartpole_swingup")
N_PLAN = 50


def hopping_trace(seconds=1.2, plant_dt=0.001, mpc_dt=0.005) -> Trace:
    """A hopper bouncing at 2.5 Hz: flight (no force, foot above ground) in half of each cycle."""
    trace = Trace(8, 2, N_PLAN, plant_dt, mpc_dt, n_contacts=1, capacity_plant=64, capacity_mpc=16)
    every = int(round(mpc_dt / plant_dt))
    for i in range(int(round(seconds / plant_dt))):
        t = i * plant_dt
        phase = np.sin(2 * np.pi * 2.5 * t)
        z = 0.35 + 0.12 * phase
        r = 0.3 - 0.05 * max(0.0, -phase)
        x = np.array([0.02 * t, z, 0.1 * np.sin(5 * t), r, 0.02, 0.0, 0.0, 0.0])
        foot_height = max(0.0, z - r)  # theta is small: cos(theta) ~ 1 is close enough for a fake
        force = np.array([0.0, 0.0]) if foot_height > 0.01 else np.array([60.0 * (1 - phase), 2.0])
        if i % every == 0:
            X = np.tile(x, (N_PLAN + 1, 1))
            X[:, 1] += np.linspace(0, 0.05, N_PLAN + 1)
            impulse = np.tile(force * mpc_dt, (N_PLAN, 1, 1))
            trace.append_mpc(t, 10 + phase, 2, 1.0, 1e-6, 0.8 + 0.1 * phase, i % 97 == 0, t / 8,
                             X, np.zeros((N_PLAN, 2)), impulse)
        trace.append_plant(t, x, np.array([0.5 * phase, 40 + 30 * phase]), force[None, :],
                           [foot_height], np.array([0, 0.6, 0, 0.3, 0, 0, 0, 0.0]))
    return trace


def cartpole_trace(seconds=0.5) -> Trace:
    trace = Trace(4, 1, 100, 0.001, 0.01, capacity_plant=64, capacity_mpc=16)
    for i in range(int(round(seconds / 0.001))):
        t = i * 0.001
        x = np.array([0.1 * t, np.pi * t / seconds, 0.1, np.pi / seconds])
        if i % 10 == 0:
            trace.append_mpc(t, 1.0, 3, 1.0, 1e-6, 2.0, False, t / 4, np.tile(x, (101, 1)),
                             np.zeros((100, 1)), np.zeros((100, 0, 2)))
        trace.append_plant(t, x, np.array([5.0]), np.zeros((0, 2)), np.zeros(0),
                           np.array([0.0, np.pi, 0.0, 0.0]))
    return trace


def write_log(path, trace, scenario, summary=True) -> None:
    logger = RunLogger(path, scenario=scenario_to_dict(scenario), files=read_files(scenario))
    logger.start(trace)
    logger.close(trace)
    if summary:
        logger.write_summary(summarize(trace, scenario))


@pytest.fixture
def hopper_log(tmp_path):
    path = tmp_path / "hop.rrd"
    write_log(path, hopping_trace(), HOPPER)
    return path


def check_one_line_error(capsys, code, *, containing):
    out = capsys.readouterr()
    assert code == 2
    assert out.err.startswith("ciddp: error: ") and out.err.count("\n") == 1, out.err
    assert containing in out.err and "Traceback" not in out.err + out.out


# ----------------------------------------------------------------------------- summary and --json
def test_replay_prints_the_summary_recomputed_from_the_log(hopper_log, tmp_path, capsys):
    json_path = tmp_path / "summary.json"
    assert replay_main(hopper_log, json_path=json_path) == 0
    expected = summarize(hopping_trace(), HOPPER)
    out = capsys.readouterr()
    assert format_summary(expected) in out.out
    assert "differs" not in out.err  # the logged summary and the recomputed one agree
    assert json.loads(json_path.read_text()) == json.loads(json.dumps(expected))
    assert expected["hops"] >= 2  # the fake really hops: the summary has something to say


def test_replay_never_overwrites_and_writes_nothing_when_refusing(hopper_log, tmp_path, capsys):
    json_path = tmp_path / "summary.json"
    json_path.write_text("earlier")
    plots = tmp_path / "plots"
    code = replay_main(hopper_log, json_path=json_path, plots_dir=plots)
    check_one_line_error(capsys, code, containing="already exists")
    assert json_path.read_text() == "earlier"
    assert not plots.exists()


def test_replay_of_a_broken_file_is_one_line(tmp_path, capsys, hopper_log):
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(hopper_log.read_bytes()[:40])
    check_one_line_error(capsys, replay_main(cut), containing="truncated or corrupt")
    check_one_line_error(capsys, replay_main(tmp_path / "missing.rrd"), containing="no such file")
    check_one_line_error(capsys, replay_main(tmp_path), containing="is a directory")


def test_a_truncated_log_replayed_from_the_command_line_prints_only_our_note(tmp_path, hopper_log):
    """rerun >= 0.46 reads a cut file itself and says so in raw, coloured Rust log lines: ciddp hands it
    only the complete prefix, and rerun's own lines stay off, so the user sees ciddp's one note."""
    import os
    import subprocess

    cut = tmp_path / "cut.rrd"
    cut.write_bytes(hopper_log.read_bytes()[: int(hopper_log.stat().st_size * 0.7)])
    env = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    result = subprocess.run([sys.executable, "-m", "ciddp.controller.cli", "replay", str(cut)], capture_output=True,
                            text=True, timeout=120, env=env, cwd=Path(__file__).resolve().parent.parent)
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"note: {cut}: truncated in the middle of a chunk"), lines
    assert "\x1b[" not in result.stderr + result.stdout and "WARN" not in result.stderr


def test_replay_of_a_truncated_log_reports_what_it_salvaged(tmp_path, capsys, hopper_log):
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(hopper_log.read_bytes()[: int(hopper_log.stat().st_size * 0.7)])
    json_path = tmp_path / "s.json"
    assert replay_main(cut, json_path=json_path) == 0
    out = capsys.readouterr()
    assert out.err.startswith(f"note: {cut}: truncated in the middle of a chunk; read its first ")
    assert json.loads(json_path.read_text())["interrupted"] is True  # no meta/status: cut off
    salvaged = read_run(cut).trace
    assert salvaged.n_plant + salvaged.n_mpc < 1200 + 240


@pytest.fixture
def fake_render(monkeypatch):
    """ciddp.controller.render.render_video writing a stand-in GIF; records each call."""
    import ciddp.controller.render as render
    calls = []

    def render_video(trace, robot, path, *, claimed=False):
        calls.append(path)
        assert not claimed or Path(path).stat().st_size == 0  # as the real one: never onto a written file
        with open(path, "wb" if claimed else "xb") as f:
            f.write(b"GIF89a")
        return 1
    monkeypatch.setattr(render, "render_video", render_video)
    return calls


def test_replay_makes_missing_output_directories_as_run_does(hopper_log, tmp_path, capsys, fake_render):
    json_path = tmp_path / "no" / "such" / "dir" / "s.json"
    plots, video = tmp_path / "new" / "plots", tmp_path / "videos" / "hop.gif"
    assert replay_main(hopper_log, json_path=json_path, plots_dir=plots, video_path=video) == 0
    assert json.loads(json_path.read_text())["hops"] >= 2
    assert len(list(plots.glob("*.png"))) == 5 and video.read_bytes() == b"GIF89a"


@pytest.mark.parametrize("flag", ["--json", "--plots", "--video"])
def test_an_output_that_cannot_be_made_is_one_line_before_any_work(hopper_log, tmp_path, capsys, fake_render,
                                                                      flag):
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    target = {"--json": a_file / "s.json", "--plots": a_file / "plots", "--video": a_file / "v.gif"}[flag]
    others = {"json_path": tmp_path / "s.json", "plots_dir": tmp_path / "plots", "video_path": tmp_path / "v.gif"}
    others[{"--json": "json_path", "--plots": "plots_dir", "--video": "video_path"}[flag]] = target
    code = replay_main(hopper_log, **others)
    out = capsys.readouterr()
    assert code == 2 and out.err.count("\n") == 1, out.err
    assert out.err.startswith(f"ciddp: error: {flag} {target}: ") and "is a file, not a directory" in out.err
    assert out.out == "" and fake_render == []  # no summary, no frame before the refusal
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hop.rrd", "notes.txt"]  # the others released
    assert a_file.read_text() == "mine"


def test_plots_onto_an_existing_file_names_the_option(hopper_log, tmp_path, capsys):
    a_file = tmp_path / "afile"
    a_file.write_text("mine")
    code = replay_main(hopper_log, plots_dir=a_file)
    check_one_line_error(capsys, code, containing=f"--plots {a_file}: exists and is not a directory")
    assert a_file.read_text() == "mine"


@pytest.mark.parametrize("outputs, flags", [
    ({"json_path": "x", "plots_dir": "x"}, ("--json x", "--plots x")),
    ({"json_path": "p/gait.png", "plots_dir": "p"}, ("--json p/gait.png", "--plots p/gait.png")),
    ({"json_path": "v.gif", "video_path": "sub/../v.gif"}, ("--json v.gif", "--video sub/../v.gif")),
])
def test_two_outputs_naming_the_same_file_are_one_line(hopper_log, tmp_path, capsys, monkeypatch, fake_render,
                                                       outputs, flags):
    monkeypatch.chdir(tmp_path)
    code = replay_main(hopper_log, **outputs)
    check_one_line_error(capsys, code, containing=f"{flags[0]} and {flags[1]}: the same path")
    assert [p.name for p in tmp_path.iterdir()] == ["hop.rrd"]


# ----------------------------------------------------------------------------- --plots
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_plots_are_written_as_png(hopper_log, tmp_path, capsys):
    plots = tmp_path / "plots"
    assert replay_main(hopper_log, plots_dir=plots) == 0
    names = sorted(p.name for p in plots.iterdir())
    assert names == ["configuration.png", "controls.png", "gait.png", "impulse.png", "solve_time.png"]
    for p in plots.iterdir():
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, p.name


def test_the_impulse_plot_draws_the_plant_and_the_plan_over_one_planner_step(hopper_log):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ciddp.controller.replay import _plot_impulse
    run = read_run(hopper_log)
    fig = _plot_impulse(plt, run, [])
    plant_line, planned = fig.axes[0].get_lines()[:2]
    planner_dt = HOPPER.model.dt
    assert planner_dt != run.trace.plant_dt
    np.testing.assert_array_equal(plant_line.get_ydata(), run.trace.force[:, 0, 0] * planner_dt)
    np.testing.assert_array_equal(planned.get_ydata(), run.trace.impulse_plan[:, 0, 0, 0])
    assert plant_line.get_label() == f"foot: plant (force x {planner_dt:g} s)"
    plt.close(fig)


def test_cartpole_plots_have_no_impulse_figure(tmp_path, capsys):
    path = tmp_path / "cp.rrd"
    write_log(path, cartpole_trace(), CARTPOLE)
    plots = tmp_path / "plots"
    assert replay_main(path, plots_dir=plots) == 0
    assert sorted(p.name for p in plots.iterdir()) == ["configuration.png", "controls.png",
                                                        "solve_time.png"]


# ----------------------------------------------------------------------------- --verify
@pytest.fixture
def fake_experiment(monkeypatch):
    """Replace controller.experiment.run_experiment with one returning a made-up trace."""
    calls = []

    def install(make_trace):
        def run_experiment(scenario):
            calls.append(scenario)
            return make_trace()
        import ciddp.controller.experiment as module
        monkeypatch.setattr(module, "run_experiment", run_experiment)
        return calls
    return install


def test_verify_passes_on_an_identical_resimulation(hopper_log, fake_experiment, capsys):
    calls = fake_experiment(hopping_trace)
    assert replay_main(hopper_log, verify=True) == 0
    out = capsys.readouterr().out
    assert "verified: 1200 plant steps and 240 MPC updates identical" in out
    assert "t, x, u, force, contact_height, x_ref, mpc_t, cost, iterations, alpha, regularization, failed, " \
           "X_plan, U_plan, impulse_plan" in out and "not compared: solve_ms, wall_s" in out
    assert calls == [HOPPER]  # re-simulated from the logged scenario (with its seed)


def test_verify_refuses_a_scenario_that_depends_on_the_wall_clock(tmp_path, fake_experiment, capsys):
    import dataclasses
    measured = dataclasses.replace(HOPPER, mpc=dataclasses.replace(HOPPER.mpc, latency="measured"))
    path = tmp_path / "measured.rrd"
    write_log(path, hopping_trace(), measured)
    calls = fake_experiment(hopping_trace)
    code = replay_main(path, verify=True, json_path=tmp_path / "s.json")
    assert capsys.readouterr().out == ""  # refused before any work: no summary printed, no output made
    assert code == 2 and calls == [] and not (tmp_path / "s.json").exists()
    replay_main(path, verify=True)
    check_one_line_error(capsys, 2, containing="measured")


def test_verify_without_the_plants_mjcf_is_one_line_before_any_work(tmp_path, fake_experiment, capsys):
    import dataclasses
    gone = dataclasses.replace(HOPPER, plant=dataclasses.replace(HOPPER.plant, mjcf=str(tmp_path / "gone.xml")))
    path = tmp_path / "gone.rrd"
    write_log(path, hopping_trace(), gone)
    calls = fake_experiment(hopping_trace)
    code = replay_main(path, verify=True)
    out, err = capsys.readouterr()
    assert code == 2 and calls == [] and out == "", out
    assert err == f"ciddp: error: cannot verify: the plant's MJCF {tmp_path / 'gone.xml'} is not there to re-simulate it\n"
    # The numbers need no MJCF: without --verify the log replays all the same.
    assert replay_main(path) == 0 and "hops" in capsys.readouterr().out


def test_a_video_of_a_robot_whose_mjcf_is_gone_is_one_line_before_any_work(tmp_path, capsys):
    mjcf = tmp_path / "copy.xml"
    mjcf.write_text((Path(HOPPER.robot_spec.mjcf_path)).read_text())
    (tmp_path / "my_hopper.py").write_text(
        "import dataclasses\nfrom ciddp.planner.robots.hopper import ROBOT as HOPPER\n"
        f"ROBOT = dataclasses.replace(HOPPER, name='my_hopper', mjcf={str(mjcf)!r})\n")
    scenario_file = tmp_path / "hop.toml"
    scenario_file.write_text('extends = "hop_in_place"\nrobot = "my_hopper.py"\n')
    path = tmp_path / "mine.rrd"
    write_log(path, hopping_trace(), load_scenario(str(scenario_file)))
    mjcf.unlink()
    code = replay_main(path, video_path=tmp_path / "v.gif", json_path=tmp_path / "s.json")
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and not (tmp_path / "v.gif").exists() and not (tmp_path / "s.json").exists()
    assert err == f"ciddp: error: --video {tmp_path / 'v.gif'}: the robot's MJCF {mjcf} is not there to render it\n"


def tampered(field, step, k, value=None):
    def make():
        trace = hopping_trace()
        arr = getattr(trace, field)
        arr[step, k] = np.nextafter(arr[step, k], np.inf) if value is None else value
        return trace
    return make


def test_verify_names_the_first_differing_step_field_and_values(hopper_log, fake_experiment, capsys):
    fake_experiment(tampered("x", 777, 2))  # one ulp in theta
    assert replay_main(hopper_log, verify=True) == 1
    out = capsys.readouterr().out
    logged = hopping_trace().x[777, 2]
    assert "plant step 777" in out and "x[2] (theta)" in out
    assert repr(float(logged)) in out and repr(float(np.nextafter(logged, np.inf))) in out


def verify_across_builds(tmp_path, fake_experiment, logged_build, fresh_build):
    """replay --verify (exit code 1) of a log made by logged_build against a re-simulation by
    fresh_build that differs from it in one ulp of x[777, 2]; the output is left for capsys."""
    logged = hopping_trace()
    logged.planner_build = logged_build
    path = tmp_path / "build.rrd"
    write_log(path, logged, HOPPER)

    def fresh():
        trace = tampered("x", 777, 2)()
        trace.planner_build = fresh_build
        return trace
    fake_experiment(fresh)
    assert replay_main(path, verify=True) == 1


def test_a_failed_verify_names_what_the_log_was_made_with_that_differs(tmp_path, fake_experiment, capsys):
    verify_across_builds(tmp_path, fake_experiment, "cc 1.0 -O3 -march=native on Some CPU", "interpreted CasADi")
    out = capsys.readouterr().out.splitlines()
    assert out[-2].startswith("verify: FAILED: plant step 777")
    assert out[-1] == ("note: the log was made with planner_build cc 1.0 -O3 -march=native on Some CPU "
                       "(here interpreted CasADi): other inputs, software or builds give other numbers "
                       "(a build or a version may differ in the last bits only)")


def test_a_failed_verify_of_the_same_build_has_no_note(tmp_path, fake_experiment, capsys):
    verify_across_builds(tmp_path, fake_experiment, "interpreted CasADi", "interpreted CasADi")
    out = capsys.readouterr().out
    assert "verify: FAILED: plant step 777" in out and "note:" not in out


def test_changed_versions_names_each_difference_and_skips_what_the_log_lacks():
    logged = {"casadi": "3.8.1", "numpy": "2.4.6", "git": None, "planner_build": "interpreted CasADi"}
    here = {"casadi": "3.8.2", "numpy": "2.4.6", "git": "abc", "planner_build": "cc -O3"}
    assert changed_versions(logged, here) == "casadi 3.8.1 (here 3.8.2); planner_build interpreted CasADi (here cc -O3)"
    assert changed_versions({"ciddp": "0.1"}, {}) == "ciddp 0.1 (here None)"
    assert changed_versions(here, here) == "" and changed_versions({}, here) == ""


def test_verify_reports_the_earlier_of_x_and_u():
    logged = hopping_trace()
    fresh = tampered("x", 600, 0)()
    fresh.u[300, 1] += 1.0
    assert first_difference(logged, fresh, None, ["tau", "f"]).startswith("plant step 300 (t = 0.3 s): u[1] (f)")


@pytest.mark.parametrize("field, index, words", [
    ("X_plan", (40, 7, 3), "MPC update 40 (t = 0.2 s): X_plan[7][3]"),
    ("U_plan", (3, 0, 1), "MPC update 3 (t = 0.015 s): U_plan[0][1]"),
    ("impulse_plan", (9, 2, 0, 1), "MPC update 9 (t = 0.045 s): impulse_plan[2][0][1]"),
    ("force", (123, 0, 1), "plant step 123 (t = 0.123 s): force[0][1]"),
    ("contact_height", (50, 0), "plant step 50 (t = 0.05 s): contact_height[0]"),
    ("x_ref", (60, 1), "plant step 60 (t = 0.06 s): x_ref[1] (z)"),
    ("cost", (7,), "MPC update 7 (t = 0.035 s): cost"),
    ("iterations", (8,), "MPC update 8 (t = 0.04 s): iterations"),
    ("failed", (11,), "MPC update 11 (t = 0.055 s): failed"),
    ("mpc_t", (12,), "MPC update 12"),
    ("t", (13,), "plant step 13"),
])
def test_verify_compares_every_raw_series(field, index, words):
    logged, fresh = hopping_trace(), hopping_trace()
    array = getattr(fresh, field)
    if array.dtype == bool:
        array[index] = not array[index]
    elif array.dtype.kind == "i":
        array[index] += 1
    else:
        array[index] = np.nextafter(array[index], np.inf)
    found = first_difference(logged, fresh, HOPPER.robot_spec.state_names, ["tau", "f"])
    assert found is not None and found.startswith(words), found


def test_verify_ignores_only_the_wall_clock_times():
    logged, fresh = hopping_trace(), hopping_trace()
    fresh.solve_ms[:] += 1.0
    fresh.wall_s[:] *= 2.0
    assert first_difference(logged, fresh) is None


def test_verify_compares_bits_not_values():
    logged, fresh = hopping_trace(), hopping_trace()
    logged.u[5, 0], fresh.u[5, 0] = 0.0, -0.0
    assert "step 5" in first_difference(logged, fresh)
    logged.u[5, 0] = fresh.u[5, 0] = np.nan
    assert first_difference(logged, fresh) is None


def test_verify_fails_when_the_resimulation_is_shorter(hopper_log, fake_experiment, capsys):
    fake_experiment(lambda: hopping_trace(seconds=1.0))
    assert replay_main(hopper_log, verify=True) == 1
    assert "plant step 1000 is missing" in capsys.readouterr().out


# ----------------------------------------------------------------------------- --video
def gl_or_skip():
    from ciddp.controller.render import gl_available
    ok, reason = gl_available()
    if not ok:
        pytest.skip(reason)


STAND_IN_MJCF = """
<mujoco>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1"/>
    <geom type="plane" size="3 1 0.1" rgba="0.8 0.8 0.8 1"/>
    <camera name="track" pos="0 -2.0 0.3" xyaxes="1 0 0 0 0 1"/>
    <body name="base">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom type="box" size="0.08 0.05 0.04" rgba="0.2 0.4 0.8 1"/>
      <body name="thigh">
        <joint name="theta" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 -0.1" mass="0.3" diaginertia="0.002 0.002 0.002"/>
        <body name="shank">
          <joint name="r" type="slide" axis="0 0 -1"/>
          <geom type="sphere" size="0.03" rgba="0.8 0.2 0.1 1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


class StandInPlant:
    """The interface render.py needs from MujocoPlant: .model, .data, .set_state(x)."""

    def __init__(self):
        import mujoco
        self._mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(STAND_IN_MJCF)
        self.data = mujoco.MjData(self.model)

    def set_state(self, x):
        self.data.qpos[:] = x[:4]
        self.data.qvel[:] = x[4:]
        self._mujoco.mj_forward(self.model, self.data)


def test_render_writes_an_animated_gif(tmp_path):
    gl_or_skip()
    from PIL import Image

    from ciddp.controller.render import render_video
    path = tmp_path / "hop.gif"
    frames = render_video(hopping_trace(seconds=0.5), HOPPER.robot_spec, path, fps=20, width=160,
                          height=120, plant=StandInPlant())
    assert frames == 10  # 0.0, 0.05, ..., 0.45 s: the steps span 0 .. 0.499 s
    with Image.open(path) as gif:
        assert gif.n_frames == frames and gif.size == (160, 120)
        gif.seek(0)
        first = np.asarray(gif.convert("RGB")).copy()
        gif.seek(5)
        middle = np.asarray(gif.convert("RGB"))
    assert not np.array_equal(first, middle), "the robot does not move in the video"
    with pytest.raises(Exception, match="already exists"):
        render_video(hopping_trace(seconds=0.1), HOPPER.robot_spec, path, plant=StandInPlant())
    with pytest.raises(Exception, match="already exists"):  # claimed, but written: still never overwritten
        render_video(hopping_trace(seconds=0.1), HOPPER.robot_spec, path, plant=StandInPlant(), claimed=True)
    claimed = tmp_path / "claimed.gif"
    claimed.touch()  # as controller.outputs.claim leaves it
    assert render_video(hopping_trace(seconds=0.1), HOPPER.robot_spec, claimed, fps=20, width=160, height=120,
                        plant=StandInPlant(), claimed=True) == 2


def test_gl_works_even_when_mujoco_was_imported_first(tmp_path):
    """mujoco reads MUJOCO_GL at import: a plant imported before the renderer must not break video."""
    gl_or_skip()
    import os
    import subprocess
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    code = "import mujoco\nfrom ciddp.controller.render import gl_available\nprint(gl_available())"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120, cwd=str(tmp_path))
    assert proc.returncode == 0 and proc.stdout.startswith("(True"), proc.stdout + proc.stderr


def test_frame_indices_pick_the_state_shown_at_each_frame_time():
    from ciddp.controller.render import frame_indices
    t = np.arange(100) * 0.001
    assert list(frame_indices(t, 50)) == [0, 20, 40, 60, 80]
    assert list(frame_indices(t[:1], 30)) == [0]


def test_mp4_without_imageio_ffmpeg_says_how_to_get_it(tmp_path, monkeypatch):
    from ciddp.controller.render import RenderError, render_video
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails as if not installed
    with pytest.raises(RenderError, match="pip install imageio-ffmpeg"):
        render_video(hopping_trace(seconds=0.1), HOPPER.robot_spec, tmp_path / "v.mp4", plant=object())
    assert not (tmp_path / "v.mp4").exists()


def test_mp4_frames_go_to_imageio_ffmpeg(tmp_path, monkeypatch):
    """The writer protocol of imageio_ffmpeg.write_frames (prime with None, send frames, close)."""
    gl_or_skip()
    received = {}

    def write_frames(path, size, fps, macro_block_size):
        received.update(path=path, size=size, fps=fps, frames=0)
        while True:  # send(None) runs up to here; each send(frame) resumes with the frame
            frame = yield
            assert frame.shape == (size[1], size[0], 3) and frame.flags.c_contiguous
            received["frames"] += 1

    fake = types.ModuleType("imageio_ffmpeg")
    fake.write_frames = write_frames
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", fake)
    from ciddp.controller.render import render_video
    n = render_video(hopping_trace(seconds=0.2), HOPPER.robot_spec, tmp_path / "v.mp4", fps=25, width=96,
                     height=64, plant=StandInPlant())
    assert n == 5 and received == {"path": str(tmp_path / "v.mp4"), "size": (96, 64), "fps": 25,
                                   "frames": 5}


def test_a_real_mp4_when_imageio_ffmpeg_is_installed(tmp_path):
    """The [video] extra: an MP4 that ffmpeg itself reads back with the frames written."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="the optional [video] extra is not installed")
    gl_or_skip()
    import subprocess
    from ciddp.controller.render import render_video
    path = tmp_path / "v.mp4"
    n = render_video(hopping_trace(seconds=0.2), HOPPER.robot_spec, path, fps=25, width=96, height=64, plant=StandInPlant())
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(path), "-map", "0:v:0", "-f", "null", "-"],
                           capture_output=True, text=True)
    assert n == 5 and probe.returncode == 0
    assert "frame=    5" in probe.stderr or "frame=5" in probe.stderr.replace(" ", ""), probe.stderr[-300:]


def test_replay_video_with_the_real_plant(hopper_log, tmp_path, capsys):
    gl_or_skip()
    from PIL import Image
    video = tmp_path / "hop.gif"
    assert replay_main(hopper_log, video_path=video) == 0
    with Image.open(video) as gif:
        assert gif.n_frames > 1 and gif.size == (480, 360)


def test_replay_reads_only_the_log(hopper_log, tmp_path):
    """The replay's trace is the logged one, bit for bit (what summary, plots and verify rely on)."""
    run = read_run(hopper_log)
    fresh = hopping_trace()
    assert first_difference(run.trace, fresh) is None
    assert run.trace.X_plan.tobytes() == fresh.X_plan.tobytes()


def test_the_video_camera_follows_a_3d_robot_over_the_ground_and_a_planar_one_along_x():
    import mujoco

    from ciddp.controller.render import _side_camera, follow
    from ciddp.planner import robots
    planar, spatial = robots.load("hopper"), robots.load("hopper3d")
    camera = _side_camera(mujoco, spatial)
    height = camera.lookat[2]
    follow(camera, np.array([0.4, -0.3, 0.55]))
    assert tuple(camera.lookat) == (0.4, -0.3, height)       # x and y followed, the height held
    side = _side_camera(mujoco, planar)
    assert (camera.azimuth - side.azimuth) % 90 == 45 and camera.elevation < side.elevation   # a quarter view, from above
    assert camera.distance == spatial.drawing.camera_distance
    camera = _side_camera(mujoco, planar)
    planar_height = camera.lookat[2]
    follow(camera, np.array([0.7, 0.5]))                       # (x, z): x followed, z is not a y
    assert tuple(camera.lookat) == (0.7, 0.0, planar_height)


# ----------------------------------------------------------------------------- four feet: plots, arrows
def go2_trot_trace(robot, seconds=2.0, dt=0.001, mpc_dt=0.025) -> Trace:
    """go2 trotting in place (diagonal pairs loaded in turn, 0.3 s stride), rolling and turning."""
    n = int(round(seconds / dt))
    trace = Trace(robot.nx, robot.nu, 25, dt, mpc_dt, n_contacts=4, dim=3, capacity_plant=64, capacity_mpc=16)
    standing = np.asarray(robot.standing, dtype=float)
    yaw, roll = robot.joint_index("yaw"), robot.joint_index(robot.roll)
    diagonal = np.array([0, 1, 1, 0])   # FL and RR, then FR and RL
    for i in range(n):
        t = i * dt
        x = standing.copy()
        x[yaw], x[roll] = 0.5 * t, 0.05 * np.sin(2 * np.pi * t)
        force = np.zeros((4, 3))
        force[:, 0] = np.where(diagonal == int(t / 0.15) % 2, 75.0, 0.0)
        if i % int(round(mpc_dt / dt)) == 0:
            trace.append_mpc(t, 1.0, 2, 1.0, 1e-6, 10.0, False, t, np.tile(x, (26, 1)), np.zeros((25, robot.nu)),
                             np.zeros((25, 4, 3)))
        trace.append_plant(t, x, np.zeros(robot.nu), force, np.zeros(4), standing)
    return trace


def go2_with_yaw(tmp_path):
    """go2_stand on a go2 whose file also names its yaw joint."""
    go2 = load_scenario("go2_stand")
    mjcf = (Path(go2.robot_spec.file).parent / go2.robot_spec.mjcf).resolve()
    robot_file = tmp_path / "go2_yaw.py"
    robot_file.write_text("import dataclasses\nfrom ciddp.planner.robots.go2 import ROBOT as GO2\n"
                          f"ROBOT = dataclasses.replace(GO2, name='go2_yaw', yaw='yaw', mjcf={str(mjcf)!r})\n")
    return load_scenario("go2_stand", overrides=[f"robot={str(robot_file)!r}", "duration=2.0"])


def test_a_3d_robot_s_plots_draw_four_feet_and_the_trunk_s_attitude(tmp_path, capsys):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ciddp.controller.replay import _plot_attitude, _plot_gait
    scenario = go2_with_yaw(tmp_path)
    path = tmp_path / "trot.rrd"
    write_log(path, go2_trot_trace(scenario.robot_spec), scenario)
    plots = tmp_path / "plots"
    assert replay_main(path, plots_dir=plots) == 0
    assert sorted(p.name for p in plots.iterdir()) == ["attitude.png", "configuration.png", "controls.png",
                                                        "gait.png", "impulse.png", "solve_time.png"]
    assert "gait              trot" in capsys.readouterr().out
    run = read_run(path)
    fig = _plot_attitude(plt, run, [])
    assert [ax.get_ylabel() for ax in fig.axes] == ["roll (deg)", "pitch (deg)", "yaw (deg)"]
    yaw_line = fig.axes[2].get_lines()[0]
    np.testing.assert_allclose(yaw_line.get_ydata(), np.degrees(0.5 * run.trace.t))
    plt.close(fig)
    fig = _plot_gait(plt, run, [])
    assert [label.get_text() for label in fig.axes[0].get_yticklabels()] == ["FL", "FR", "RL", "RR"]
    # each foot's stance bars: 0.15 s on, 0.15 s off, FL's first at 0
    bars = fig.axes[0].collections
    assert len(bars) == 4 and len(bars[0].get_paths()) == 7
    plt.close(fig)


def test_a_planar_robot_has_no_attitude_plot(hopper_log):
    from ciddp.controller.replay import plot_names
    assert "attitude" not in plot_names(read_run(hopper_log))


def test_the_video_draws_one_force_arrow_per_loaded_foot():
    import mujoco

    from ciddp.controller.render import add_arrows
    from ciddp.controller.world import FORCE_ARROW_M_PER_N, contact_points, force_vectors
    from ciddp.planner import robots
    go2 = robots.load("go2")
    model = mujoco.MjModel.from_xml_path(str(go2.mjcf_path))
    scene = mujoco.MjvScene(model, maxgeom=100)
    x = np.asarray(go2.standing, dtype=float)
    feet = contact_points(go2, x)[0]
    force = np.array([[40.0, 2.0, -1.0], [38.0, 0.0, 0.0], [0.0, 0.0, 0.0], [35.0, 0.0, 0.0]])
    vectors = force_vectors(force) * FORCE_ARROW_M_PER_N
    assert add_arrows(mujoco, scene, feet, vectors) == 3 and scene.ngeom == 3   # RL carries nothing
    first = scene.geoms[0]
    assert first.type == mujoco.mjtGeom.mjGEOM_ARROW
    np.testing.assert_allclose(first.pos, feet[0], atol=1e-12)
    assert first.size[2] == pytest.approx(np.linalg.norm(vectors[0]))   # the arrow's length: the force's
    np.testing.assert_allclose(vectors[0], [0.01, -0.005, 0.2])
    # the feet at the standing pose, on the ground at the four corners
    assert np.all(np.abs(feet[:, 2]) < 1e-3) and np.all(np.sign(feet[:, 0]) == [1, 1, -1, -1])
    assert np.all(np.sign(feet[:, 1]) == [1, -1, 1, -1])
