"""Scenario files: every shipped one loads; every kind of bad input is one clear line."""

import dataclasses
import json
import math

import numpy as np
import pytest

from ciddp.controller.scenario import (RUNS_DIR, Scenario, ScenarioError, list_scenarios, load_scenario,
                                 parse_override, scenario_from_dict, scenario_to_dict)
from samples import MINIMAL_HOPPER

REPO = RUNS_DIR.parent
SHIPPED = sorted(p.stem for p in RUNS_DIR.glob("*.toml"))



def write(tmp_path, text, name="x.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def error_of(path, **kwargs) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


# ----------------------------------------------------------------------------- shipped files
def test_the_paper_experiments_are_shipped():
    assert {"hop_in_place", "sideways_hop", "hop_forward", "cartpole_swingup"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_loads_and_round_trips(name):
    s = load_scenario(name)
    assert s.name == name and s.description
    assert len(s.initial_state) == s.nx and len(s.start_noise) == s.nx
    assert len(s.cost.control) == s.nu
    rebuilt = scenario_from_dict(json.loads(json.dumps(scenario_to_dict(s))))
    assert rebuilt == s
    assert scenario_to_dict(rebuilt) == scenario_to_dict(s)


def test_hop_in_place_is_the_design_experiment():
    s = load_scenario("hop_in_place")
    assert s.robot == "hopper" and s.duration == 3.0 and s.plant.kind == "mujoco"
    assert s.initial_state == (0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0)
    assert s.start_noise[0] > 0 and s.start_noise[2] > 0  # a symmetric start tests no drift
    # the task: a base height out of reach standing, everything else at rest
    target = s.reference.target
    assert target[1] == 0.6 and target[0] == target[2] == 0.0 and not any(target[4:])
    assert s.reference.kind == "constant"
    assert s.cost.terminal == s.cost.state
    assert s.cost.state_lower[2:4] == (-0.8, 0.15) and s.cost.state_upper[2:4] == (0.8, 0.45)
    assert (s.model.rho, s.model.rho_sep) == (0.1, 0.01)


def test_cartpole_swingup_goes_from_hanging_to_upright():
    s = load_scenario("cartpole_swingup")
    assert s.robot == "cartpole" and s.duration == 5.0
    assert s.initial_state[1] == 0.0 and s.reference.target[1] == pytest.approx(math.pi)
    assert s.plant.actuator_noise == (5.0,)


def test_sideways_and_forward_references():
    assert load_scenario("sideways_hop").initial_state[0] == -0.5
    forward = load_scenario("hop_forward")
    assert forward.reference.kind == "velocity" and forward.reference.velocity[0] == 0.5
    assert forward.reference.target[1] == 0.3


def test_list_scenarios_gives_names_and_descriptions():
    listed = dict(list_scenarios())
    assert set(listed) == set(SHIPPED)
    assert "hop" in listed["hop_in_place"]


def test_a_name_works_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_scenario("hop_in_place").name == "hop_in_place"


# ----------------------------------------------------------------------------- defaults
def test_robot_specific_defaults(tmp_path):
    hopper = load_scenario(write(tmp_path, MINIMAL_HOPPER))
    assert (hopper.mpc.horizon, hopper.mpc.rate_hz, hopper.model.dt) == (50, 200.0, 0.005)
    assert hopper.start_noise == (0.0,) * 8 and hopper.seed == 0
    assert hopper.name == "x"
    cartpole = load_scenario(write(tmp_path, """
robot = "cartpole"
duration = 1
initial_state = [0, 0, 0, 0]
[cost]
state = [1, 1, 1, 1]
control = [1e-3]
[reference]
target = [0, 3.14159, 0, 0]
""", "cp.toml"))
    assert (cartpole.mpc.horizon, cartpole.mpc.rate_hz, cartpole.model.dt) == (100, 100.0, 0.01)
    assert isinstance(cartpole.duration, float) and cartpole.initial_state == (0.0,) * 4


def test_pushes_are_an_array_of_tables(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL_HOPPER + """
[[plant.pushes]]
time = 0.5
impulse = [1.0, 0]
[[plant.pushes]]
time = 1
impulse = [-2, 0.5]
"""))
    assert [(p.time, p.impulse) for p in s.plant.pushes] == [(0.5, (1.0, 0.0)), (1.0, (-2.0, 0.5))]
    assert scenario_from_dict(scenario_to_dict(s)) == s


# ----------------------------------------------------------------------------- bad input
BAD = [
    # (what is changed, text appended or substituted, words the message must hold)
    ("unknown top-level key", MINIMAL_HOPPER.replace("duration", "durration"), ["durration", "unknown key"]),
    ("unknown key in a table", MINIMAL_HOPPER + "[model]\nrhoo = 0.1\n", ["model.rhoo", "unknown key"]),
    ("unknown table", MINIMAL_HOPPER + "[modle]\nrho = 0.1\n", ["modle", "unknown key"]),
    ("wrong list length", MINIMAL_HOPPER.replace("state = [10, 100, 5, 100, 1, 1, 0.1, 0.1]",
                                                 "state = [10, 100, 5, 100, 1, 1, 0.1]"),
     ["cost.state", "expected 8 numbers, got 7"]),
    ("string for a number", MINIMAL_HOPPER + "[model]\nrho = \"big\"\n", ["model.rho", "expected a number"]),
    ("bool for a number", MINIMAL_HOPPER.replace("duration = 1.0", "duration = true"),
     ["duration", "expected a number", "boolean"]),
    ("float for an int", MINIMAL_HOPPER + "[mpc]\nhorizon = 50.5\n", ["mpc.horizon", "expected an integer"]),
    ("scalar for a list", MINIMAL_HOPPER.replace("control = [1e-2, 1e-4]", "control = 1e-2"),
     ["cost.control", "expected an array of 2 numbers"]),
    ("string in a list", MINIMAL_HOPPER.replace("control = [1e-2, 1e-4]", "control = [1e-2, \"a\"]"),
     ["cost.control[1]", "expected a number"]),
    ("negative duration", MINIMAL_HOPPER.replace("duration = 1.0", "duration = -1.0"), ["duration", "> 0"]),
    ("negative rho", MINIMAL_HOPPER + "[model]\nrho = -0.1\n", ["model.rho", ">= 0"]),
    ("zero horizon", MINIMAL_HOPPER + "[mpc]\nhorizon = 0\n", ["mpc.horizon", "in [1, 1000]"]),
    ("huge horizon", MINIMAL_HOPPER + "[mpc]\nhorizon = 100000\n", ["mpc.horizon", "in [1, 1000]"]),
    ("negative planner step", MINIMAL_HOPPER + "[model]\ndt = -0.005\n", ["model.dt", "> 0"]),
    ("unknown integrator", MINIMAL_HOPPER + "[model]\nintegrator = 'rk4'\n", ["model.integrator", "'explicit'"]),
    ("duration below a plant step", MINIMAL_HOPPER.replace("duration = 1.0", "duration = 0.0001"),
     ["duration", "at least one plant step"]),
    ("plant step longer than the run", MINIMAL_HOPPER + "[plant]\ndt = 2.0\n", ["duration", "at least one plant step"]),
    ("unknown robot", MINIMAL_HOPPER.replace('"hopper"', '"walker"'), ["robot", "unknown robot 'walker'"]),
    ("missing robot file", MINIMAL_HOPPER.replace('"hopper"', '"nowhere/robot.py"'), ["robot", "robot file not found"]),
    ("rate not dividing the plant rate", MINIMAL_HOPPER + "[mpc]\nrate_hz = 300.0\n",
     ["mpc.rate_hz", "whole number of plant steps"]),
    ("MPC faster than the plant", MINIMAL_HOPPER + "[mpc]\nrate_hz = 2000.0\n", ["mpc.rate_hz"]),
    ("unknown plant kind", MINIMAL_HOPPER + "[plant]\nkind = \"gazebo\"\n", ["plant.kind", "'mujoco'", "'gazebo'"]),
    ("unknown reference kind", MINIMAL_HOPPER.replace("[reference]", "[reference]\nkind = \"sine\""),
     ["reference.kind", "'sine'"]),
    ("unknown latency", MINIMAL_HOPPER + "[mpc]\nlatency = \"soon\"\n", ["mpc.latency"]),
    ("unknown latency compensation", MINIMAL_HOPPER + "[mpc]\nlatency_compensation = \"guess\"\n",
     ["mpc.latency_compensation", "'predict'", "'guess'"]),
    ("missing robot", MINIMAL_HOPPER.replace("robot = \"hopper\"", ""), ["robot", "missing required key"]),
    ("missing required key", MINIMAL_HOPPER.replace("control = [1e-2, 1e-4]", ""),
     ["cost.control", "missing required key"]),
    ("missing reference target", MINIMAL_HOPPER.replace("target = [0.0, 0.6, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]", ""),
     ["reference.target", "missing required key"]),
    ("a table where a number goes", MINIMAL_HOPPER.replace("duration = 1.0", "duration = {x = 1}"),
     ["duration", "expected a number, got a table"]),
    ("a number where a table goes", "model = 3\n" + MINIMAL_HOPPER, ["model", "expected a table"]),
    ("negative start noise", "start_noise = [0, 0, -0.1, 0, 0, 0, 0, 0]\n" + MINIMAL_HOPPER,
     ["start_noise[2]", ">= 0"]),
    ("negative seed", MINIMAL_HOPPER.replace("duration = 1.0", "duration = 1.0\nseed = -3"), ["seed", ">= 0"]),
    ("zero control weight", MINIMAL_HOPPER.replace("control = [1e-2, 1e-4]", "control = [1e-2, 0]"),
     ["cost.control[1]", "> 0"]),
    ("lower bound above upper", MINIMAL_HOPPER.replace("[reference]",
     "state_lower = [0, 0, 1, 0, 0, 0, 0, 0]\nstate_upper = [1, 1, 0.5, 1, 1, 1, 1, 1]\n[reference]"),
     ["cost.state_lower[2]", "cost.state_upper[2]"]),
    ("velocity kind without velocity", MINIMAL_HOPPER.replace("[reference]", "[reference]\nkind = \"velocity\""),
     ["reference.velocity", "missing required key"]),
    ("velocity of the wrong length",
     MINIMAL_HOPPER.replace("[reference]", "[reference]\nkind = \"velocity\"\nvelocity = [0.5, 0, 0, 0, 0]"),
     ["reference.velocity", "expected 4 numbers, got 5"]),
    ("step initial with a constant kind", MINIMAL_HOPPER.replace(
        "[reference]", "[reference]\ninitial = [0, 0.3, 0, 0.3, 0, 0, 0, 0]"), ["reference.initial", "step"]),
    ("actuator noise of the wrong length", MINIMAL_HOPPER + "[plant]\nactuator_noise = [5.0]\n",
     ["plant.actuator_noise", "expected 2 numbers, got 1"]),
    ("push with a 3-vector", MINIMAL_HOPPER + "[[plant.pushes]]\ntime = 1.0\nimpulse = [1, 0, 0]\n",
     ["plant.pushes[0].impulse", "expected 2 numbers, got 3"]),
    ("push without a time", MINIMAL_HOPPER + "[[plant.pushes]]\nimpulse = [1, 0]\n",
     ["plant.pushes[0].time", "missing required key"]),
    ("push with an unknown key", MINIMAL_HOPPER + "[[plant.pushes]]\ntime = 1\nimpulse = [1, 0]\nforce = 2\n",
     ["plant.pushes[0].force", "unknown key"]),
    ("nan", MINIMAL_HOPPER + "[model]\nrho = nan\n", ["model.rho", "finite"]),
    ("ddp gamma out of range", MINIMAL_HOPPER + "[ddp]\narmijo_gamma = 1.5\n", ["ddp.armijo_gamma"]),
    ("latency_s without fixed latency", MINIMAL_HOPPER + "[mpc]\nlatency_s = 0.01\n", ["mpc.latency_s"]),
    ("step_time with a constant kind", MINIMAL_HOPPER.replace("[reference]", "[reference]\nstep_time = 1.0"),
     ["reference.step_time", "step"]),
    ("hopper foot in the ground", MINIMAL_HOPPER.replace("initial_state = [0.0, 0.3,", "initial_state = [0.0, 0.2,"),
     ["initial_state", "below the ground"]),
    ("hopper leg beyond its range", MINIMAL_HOPPER.replace("initial_state = [0.0, 0.3, 0.0, 0.3,",
                                                          "initial_state = [0.0, 0.6, 0.0, 0.5,"),
     ["initial_state[3]", "r must be in"]),
    ("TOML syntax error", MINIMAL_HOPPER + "[model\nrho = 1\n", ["TOML syntax error", "line"]),
]


@pytest.mark.parametrize("what, text, words", BAD, ids=[b[0] for b in BAD])
def test_bad_input_is_one_line_naming_file_and_key(tmp_path, what, text, words):
    path = write(tmp_path, text)
    message = error_of(path)
    assert message.startswith(f"{path}: "), message
    for word in words:
        assert word in message, message


def test_int_is_accepted_for_float_and_becomes_float(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL_HOPPER + "[model]\nrho = 1\n"))
    assert s.model.rho == 1.0 and isinstance(s.model.rho, float)
    assert s.cost.state[1] == 100.0 and isinstance(s.cost.state[1], float)


def test_infinite_soft_bounds_are_allowed_but_not_infinite_weights(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL_HOPPER.replace(
        "[reference]", "state_upper = [inf, inf, 0.8, 0.45, inf, inf, inf, inf]\n[reference]")))
    assert s.cost.state_upper[0] == math.inf
    message = error_of(write(tmp_path, MINIMAL_HOPPER.replace("control = [1e-2, 1e-4]", "control = [1e-2, inf]")))
    assert "cost.control[1]" in message


def test_missing_file_and_unknown_name(tmp_path):
    missing = str(tmp_path / "nope.toml")
    assert error_of(missing) == f"{missing}: no such file"
    message = error_of("no_such_scenario")
    assert "no_such_scenario" in message and "hop_in_place" in message  # lists what exists


# ----------------------------------------------------------------------------- overrides
def test_overrides_set_dotted_keys(tmp_path):
    s = load_scenario("hop_in_place", overrides=[
        "cost.range_weight=10", "model.rho=0", "duration=2", "plant.actuator_noise=[5.0, 1]",
        "plant.kind=model", 'reference.kind="step"', "seed=7"])
    assert s.cost.range_weight == 10.0 and s.model.rho == 0.0 and s.duration == 2.0
    assert s.plant.actuator_noise == (5.0, 1.0) and s.plant.kind == "model"
    assert s.reference.kind == "step" and s.seed == 7
    assert load_scenario("hop_in_place").duration == 3.0  # the file is untouched


def test_flags_win_over_set():
    s = load_scenario("hop_in_place", overrides=["duration=2", "seed=1"], plant="model", duration=0.5, seed=4)
    assert (s.duration, s.seed, s.plant.kind) == (0.5, 4, "model")


def test_overrides_into_a_missing_table():
    s = load_scenario("cartpole_swingup", overrides=["ddp.max_iter=3"])
    assert s.ddp.max_iter == 3


@pytest.mark.parametrize("override, words", [
    ("model.rhoo=1", ["model.rhoo", "unknown key", "--set"]),
    ("model.rho=-1", ["model.rho", ">= 0", "--set"]),
    ("cost.state=[1, 2]", ["cost.state", "expected 8 numbers, got 2"]),
    ("duration", ["expected key=value"]),
    ("cost.state=[1, 2", ["cost.state", "not a TOML value"]),
    ("a.b.c=1", ["a.b.c"]),
    ("duration.x=1", ["duration", "expected a table"]),
])
def test_bad_overrides_are_one_line(override, words):
    message = error_of("hop_in_place", overrides=[override])
    for word in words:
        assert word in message, message


def test_bad_flag_values_are_scenario_errors():
    assert "plant.kind" in error_of("hop_in_place", plant="gazebo")
    assert "duration" in error_of("hop_in_place", duration=-1.0)


def test_parse_override_values_are_toml():
    assert parse_override("a.b=1") == ("a.b", 1)
    assert parse_override("a.b=1.5") == ("a.b", 1.5)
    assert parse_override("a=[1, 2.0]") == ("a", [1, 2.0])
    assert parse_override("a=true") == ("a", True)
    assert parse_override("a = model") == ("a", "model")
    assert parse_override('a="x y"') == ("a", "x y")


# ----------------------------------------------------------------------------- dict round trip
def test_to_dict_is_complete_and_plain():
    d = scenario_to_dict(load_scenario("hop_in_place"))
    assert set(d) == {"name", "description", "robot", "duration", "seed", "initial_state", "start_noise",
                      "model", "ddp", "cost", "mpc", "reference", "plant"}
    assert d["mpc"]["horizon"] == 50 and d["ddp"]["reg_factor"] == 1.6  # defaults are written out
    assert isinstance(d["cost"]["state"], list)
    assert json.loads(json.dumps(d)) == d


def test_from_dict_validates_like_a_file():
    d = scenario_to_dict(load_scenario("hop_in_place"))
    d["model"]["rho"] = -1.0
    with pytest.raises(ScenarioError, match=r"^<log>: model\.rho: must be >= 0"):
        scenario_from_dict(d)
    with pytest.raises(ScenarioError, match="expected a table"):
        scenario_from_dict([1, 2])


def test_round_trip_changes_nothing_a_default_could_change():
    s = load_scenario("hop_in_place", overrides=["mpc.horizon=30", "ddp.n_alphas=4", "plant.friction=0.5"])
    rebuilt = scenario_from_dict(scenario_to_dict(s), source="elsewhere")
    assert rebuilt == s and rebuilt.source == "elsewhere"
    assert rebuilt.mpc.horizon == 30 and rebuilt.plant.friction == 0.5


def test_scenario_is_frozen():
    s = load_scenario("hop_in_place")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.duration = 1.0  # type: ignore[misc]
    assert isinstance(s, Scenario)


def test_a_step_reference(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL_HOPPER.replace(
        "[reference]", '[reference]\nkind = "step"\nstep_time = 0.5\ninitial = [0, 0.3, 0, 0.3, 0, 0, 0, 0]')))
    assert s.reference.kind == "step" and s.reference.step_time == 0.5
    assert s.reference.initial == (0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- extends, defaults from the robot
def test_extends_inherits_everything_it_does_not_set(tmp_path):
    child = write(tmp_path, 'extends = "hop_in_place"\nduration = 1.5\n[plant]\nfriction = 0.5\n', "child.toml")
    base, s = load_scenario("hop_in_place"), load_scenario(child)
    assert s.name == "child" and s.duration == 1.5 and s.plant.friction == 0.5
    assert s.cost == base.cost and s.reference == base.reference and s.plant.dt == base.plant.dt


def test_the_perturbed_hop_extends_hop_in_place():
    base, perturbed = load_scenario("hop_in_place"), load_scenario("hop_in_place_perturbed")
    assert "extends" in (RUNS_DIR / "hop_in_place_perturbed.toml").read_text()
    assert perturbed.cost == base.cost and perturbed.mpc == base.mpc
    assert perturbed.plant.mass_scale == 1.15 and len(perturbed.plant.pushes) == 2


def test_extends_a_path_relative_to_the_file_and_chains(tmp_path):
    (tmp_path / "sub").mkdir()
    write(tmp_path, 'extends = "hop_in_place"\nseed = 3\n', "a.toml")
    child = write(tmp_path / "sub", 'extends = "../a.toml"\nduration = 0.5\n', "b.toml")
    s = load_scenario(child)
    assert s.seed == 3 and s.duration == 0.5


@pytest.mark.parametrize("text, words", [
    ('extends = "b.toml"\n', ["extends", "cycle"]),
    ('extends = 3\n', ["extends", "expected a scenario name or path"]),
    ('extends = "no_such_scenario"\n', ["extends", "no scenario named 'no_such_scenario'"]),
])
def test_bad_extends_is_one_line(tmp_path, text, words):
    write(tmp_path, 'extends = "a.toml"\n', "b.toml")
    message = error_of(write(tmp_path, text, "a.toml"))
    for word in words:
        assert word in message


def test_soft_state_ranges_default_to_the_joint_limits(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL_HOPPER))
    assert s.cost.state_lower[2:4] == (-0.8, 0.15) and s.cost.state_upper[2:4] == (0.8, 0.45)
    assert s.cost.state_lower[0] == -1e9 and s.cost.state_upper[7] == 1e9
    cart = load_scenario("cartpole_swingup")  # no joint limits: no soft ranges
    assert cart.cost.state_lower is None and cart.cost.state_upper is None


def test_initial_state_defaults_to_standing_and_is_checked_against_the_joints(tmp_path):
    text = MINIMAL_HOPPER.replace("initial_state = [0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]\n", "")
    assert load_scenario(write(tmp_path, text)).initial_state == (0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0)
    assert "initial_state[3]: r must be in [0.15, 0.45]" in error_of(
        write(tmp_path, MINIMAL_HOPPER.replace("0.0, 0.3, 0.0, 0.3, 0.0", "0.0, 0.3, 0.0, 0.5, 0.0", 1), "r.toml"))
    assert "contact 'foot' starts 0.1 m below the ground" in error_of(
        write(tmp_path, MINIMAL_HOPPER.replace("0.0, 0.3, 0.0, 0.3, 0.0", "0.0, 0.2, 0.0, 0.3, 0.0", 1), "z.toml"))


@pytest.mark.parametrize("change, message", [
    (("0.0, 0.3, 0.0, 0.3, 0.0", "1e300, 0.3, 0.0, 0.3, 0.0"), "initial_state[0]: initial_state[0] +- start_noise[0] "
                                                               "reaches 1e+300, beyond the plant's bound 1e+10"),
    (("initial_state = [0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]\n", "initial_state = [0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]\nstart_noise = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2e10, 0.0]\n"),
     "start_noise[6]: initial_state[6] +- start_noise[6] reaches 2e+10"),
    (("initial_state = [0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]\n", "initial_state = [0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]\nstart_noise = [0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0]\n"),
     "start_noise[3]: r starts at 0.3 +- 0.2, outside its range [0.15, 0.45]"),
], ids=["huge-start", "huge-noise", "noise-past-a-joint-limit"])
def test_every_start_the_noise_can_draw_is_checked(tmp_path, change, message):
    assert message in error_of(write(tmp_path, MINIMAL_HOPPER.replace(*change, 1)))


def test_a_latency_as_long_as_the_run_is_refused(tmp_path):
    path = write(tmp_path, MINIMAL_HOPPER)
    assert load_scenario(str(path), duration=0.05, overrides=["plant.latency_steps=49"]).plant.latency_steps == 49
    with pytest.raises(ScenarioError, match=r"plant.latency_steps: must be less than the run's 50 plant steps "
                                            r"\(duration / plant.dt\), got 1000000000 \(from --set\)"):
        load_scenario(str(path), duration=0.05, overrides=["plant.latency_steps=1000000000"])


def test_a_plant_mjcf_that_is_not_a_file_names_the_key(tmp_path):
    (tmp_path / "models").mkdir()
    for value, problem in (("models", "is a directory"), ("missing.xml", "no such file")):
        text = MINIMAL_HOPPER + f"[plant]\nmjcf = \"{value}\"\n"
        assert f"plant.mjcf: {tmp_path / value}: {problem}" in error_of(write(tmp_path, text))


def test_an_override_error_names_where_the_override_came_from(tmp_path):
    path = str(write(tmp_path, MINIMAL_HOPPER))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides=["plant.nothing=1"], overrides_origin="the sweep")
    assert str(info.value).endswith("(from the sweep)")
    with pytest.raises(ScenarioError, match=r"duration: expected a table, got an integer \(from --set\)"):
        load_scenario(path, overrides=["duration=1", "duration.x=1"])


def test_deeply_nested_toml_is_one_line(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * 100000 + "]" * 100000 + "\n")
    assert "nested too deeply" in error_of(str(path))


def test_a_directory_is_not_a_scenario(tmp_path):
    assert "is a directory" in error_of(str(tmp_path) + "/")


ROBOT_WITH_DEFAULTS = """
import dataclasses
from ciddp.planner.robots.hopper import ROBOT as HOPPER
ROBOT = dataclasses.replace(HOPPER, name="defaulted", mjcf={mjcf!r}, scenario_defaults={defaults})
"""


@pytest.mark.parametrize("defaults, message", [
    ('{"mpc.horizn": 40}', "robot: {robot}: scenario_defaults: 'mpc.horizn' is not a scenario key "
                           "(did you mean 'mpc.horizon'?)"),
    ('{"mpc.horizon": -5}', "mpc.horizon: must be in [1, 1000], got -5 (the default of the robot file {robot}, "
                            "scenario_defaults)"),
    ('{"model.dt": "fast"}', "model.dt: expected a number, got a string 'fast' (the default of the robot file "
                             "{robot}, scenario_defaults)"),
])
def test_a_robot_files_bad_scenario_default_is_blamed_on_the_robot_file(tmp_path, defaults, message):
    robot = tmp_path / "defaulted.py"
    robot.write_text(ROBOT_WITH_DEFAULTS.format(mjcf=str(REPO / "mjcf" / "hopper.xml"), defaults=defaults))
    scenario = write(tmp_path, MINIMAL_HOPPER.replace('robot = "hopper"', 'robot = "defaulted.py"'))
    assert error_of(scenario) == f"{scenario}: " + message.format(robot=robot)


def test_a_robot_files_scenario_default_applies_where_the_scenario_is_silent(tmp_path):
    robot = tmp_path / "defaulted.py"
    robot.write_text(ROBOT_WITH_DEFAULTS.format(mjcf=str(REPO / "mjcf" / "hopper.xml"),
                                                defaults='{"mpc.horizon": 17}'))
    text = MINIMAL_HOPPER.replace('robot = "hopper"', 'robot = "defaulted.py"')
    assert load_scenario(write(tmp_path, text)).mpc.horizon == 17
    assert load_scenario(write(tmp_path, text + "[mpc]\nhorizon = 9\n")).mpc.horizon == 9


def test_extends_takes_max_extends_depth_levels_and_no_more(tmp_path):
    from ciddp.controller.scenario import MAX_EXTENDS_DEPTH
    (tmp_path / "s0.toml").write_text('extends = "hop_in_place"\n')
    for i in range(1, MAX_EXTENDS_DEPTH + 1):
        (tmp_path / f"s{i}.toml").write_text(f'extends = "s{i - 1}.toml"\n')
    # s{D-1} extends D times (down to hop_in_place); s{D} once more
    assert load_scenario(str(tmp_path / f"s{MAX_EXTENDS_DEPTH - 1}.toml")).robot == "hopper"
    assert f"more than {MAX_EXTENDS_DEPTH} levels" in error_of(str(tmp_path / f"s{MAX_EXTENDS_DEPTH}.toml"))


def test_a_robot_file_given_as_a_scenario_says_what_it_is():
    assert error_of("my_robot.py") == ('my_robot.py: is a robot file, not a scenario; a scenario (a name in runs/ '
                                       'or a .toml file) names it with robot = "my_robot.py"')


def test_a_waypoint_reference(tmp_path):
    from ciddp.controller.reference import Reference
    text = MINIMAL_HOPPER.replace("[reference]\n", '[reference]\nkind = "waypoints"\n') + (
        "[[reference.waypoints]]\ntime = 0.5\ntarget = [0.0, 0.7, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]\n"
        "[[reference.waypoints]]\ntime = 2.0\ntarget = [0.0, 0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]\n")
    s = load_scenario(write(tmp_path, text))
    ref = Reference(s.reference, s.nx)
    assert [ref.at(t)[1] for t in (0.0, 0.49, 0.5, 1.9, 2.0, 9.0)] == [0.6, 0.6, 0.7, 0.7, 0.4, 0.4]
    out = np.zeros((5, 8))
    ref.horizon(0.4, 4, 0.05, out)  # t = 0.4, 0.45, 0.5, 0.55, 0.6
    assert out[:, 1].tolist() == [0.6, 0.6, 0.7, 0.7, 0.7]
    unordered = text.replace("time = 2.0", "time = 0.1")
    assert "reference.waypoints: must be in time order" in error_of(write(tmp_path, unordered, "u.toml"))
    assert "reference.waypoints[0].target: expected 8 numbers" in error_of(
        write(tmp_path, text.replace("[0.0, 0.7, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]", "[0.7]"), "short.toml"))
