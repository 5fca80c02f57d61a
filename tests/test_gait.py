"""Four feet's gait figures from the plant's force (controller/gait.py), on synthetic go2 traces.

Each trace is 3 s at 1 kHz (ten strides of 0.3 s): contact k is loaded (30 N) for a stance from
offsets[k] + i * stride, unloaded (0 N) otherwise. Go2's contacts in order: FL, FR, RL, RR.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from ciddp.controller import gait
from ciddp.controller.scenario import load_scenario
from ciddp.controller.summary import format_summary, summarize
from ciddp.controller.trace import Trace

GO2 = load_scenario("go2_stand")
STRIDE_S, DT, N = 0.3, 0.001, 3000
FL, FR, RL, RR = range(4)


def periodic(offsets_s, stance_s=0.18, stride_s=STRIDE_S, n=N):
    """Normal forces [n, 4] (N): loaded for stance_s from each offsets_s[k] + i * stride_s."""
    steps = np.arange(n)
    stride, stance = round(stride_s / DT), round(stance_s / DT)
    return np.stack([np.where(np.mod(steps - round(o / DT), stride) < stance, 30.0, 0.0) for o in offsets_s], axis=1)


def go2_run(normal, scenario=GO2, yaw=None) -> dict:
    """The summary of a go2 trace standing still with these normal forces [T, 4] (and yaw [T], rad)."""
    robot = scenario.robot_spec
    normal = np.asarray(normal, dtype=float)
    trace = Trace.for_run(scenario, capacity_plant=len(normal), capacity_mpc=1)
    x = np.asarray(robot.standing, dtype=float)
    for i, n in enumerate(normal):
        if yaw is not None:
            x = x.copy()
            x[robot.joint_index("yaw")] = yaw[i]
        force = np.zeros((4, 3))
        force[:, 0] = n
        trace.append_plant(i * DT, x, np.zeros(robot.nu), force, np.zeros(4), x)
    return summarize(trace, scenario)


def offsets(s) -> dict:
    return s["gait"]["touchdown_offset_strides"]


# ----------------------------------------------------------------------------- the layout
def test_go2s_layout_has_front_and_left_from_its_standing_pose():
    layout = gait.contact_layout(GO2.robot_spec)
    assert layout["front"] == [True, True, False, False]
    assert layout["left"] == [True, False, True, False]   # left is +y
    groups = gait.contact_groups(layout)
    assert groups["front_left_diagonal"] == [FL, RR] and groups["front_right_diagonal"] == [FR, RL]
    assert groups["left"] == [FL, RL] and groups["hind"] == [RL, RR]
    # one foot on a 3-D robot, or a planar robot: no sides
    assert gait.contact_layout(load_scenario("hopper3d_in_place").robot_spec)["left"] is None
    assert gait.contact_layout(load_scenario("quadruped_stand").robot_spec)["left"] is None


# ----------------------------------------------------------------------------- trot and pace
def test_a_trot():
    # Each diagonal pair 10 ms (1/30 stride) apart, the pairs half a stride apart.
    s = go2_run(periodic((0.0, 0.15, 0.16, 0.01)))
    g = s["gait"]
    assert g["pattern"] == "trot" and g["stride_s"] == pytest.approx(STRIDE_S)
    assert offsets(s)["front_left_diagonal"] == pytest.approx(1 / 30)
    assert offsets(s)["front_right_diagonal"] == pytest.approx(1 / 30)
    # the four cross pairs are 0.5 or 0.467 strides apart
    assert 0.467 <= offsets(s)["diagonal_vs_diagonal"] <= 0.5
    assert g["last_2s"]["pattern"] == "trot"
    assert g["last_2s"]["touchdown_offset_strides"]["front_left_diagonal"] == pytest.approx(1 / 30)
    assert s["hops"] == 0 and g["support"]["both"] == 1.0  # a trot always has a front and a hind foot down
    assert "front left diagonal 0.03" in format_summary(s)


def test_a_trot_whose_diagonal_pair_lands_0_15_stride_apart_is_no_trot():
    s = go2_run(periodic((0.0, 0.15, 0.15, 0.045)))
    assert offsets(s)["front_left_diagonal"] == pytest.approx(0.15)
    assert offsets(s)["front_right_diagonal"] == pytest.approx(0.0)
    assert s["gait"]["pattern"] == "other"


def test_a_trot_whose_pairs_are_0_3_stride_apart_is_no_trot():
    s = go2_run(periodic((0.0, 0.09, 0.09, 0.0)))
    assert offsets(s)["diagonal_vs_diagonal"] == pytest.approx(0.3)
    assert s["gait"]["pattern"] == "other"


def test_a_pace():
    s = go2_run(periodic((0.0, 0.15, 0.0, 0.15)))
    assert s["gait"]["pattern"] == "pace"
    assert offsets(s)["left"] == 0.0 and offsets(s)["right"] == 0.0
    assert offsets(s)["left_vs_right"] == pytest.approx(0.5)
    assert offsets(s)["front_left_diagonal"] == pytest.approx(0.5)


# ----------------------------------------------------------------------------- bound
def test_a_bound_with_front_only_and_hind_only_support():
    # front pair 10 ms apart, hind pair likewise, the hind half a stride after the front
    s = go2_run(periodic((0.0, 0.01, 0.15, 0.16)))
    g = s["gait"]
    assert g["pattern"] == "bound"
    assert offsets(s)["front"] == pytest.approx(1 / 30) and offsets(s)["hind"] == pytest.approx(1 / 30)
    assert 0.467 <= offsets(s)["front_vs_hind"] <= 0.5
    # front loaded over [0, 190) of each 300 ms, hind over [150, 340): exactly ten strides
    assert g["support"] == pytest.approx({"front_only": 110 / 300, "hind_only": 110 / 300,
                                          "both": 80 / 300, "none": 0.0})


def test_a_bound_whose_pairs_are_0_25_stride_apart_is_no_bound():
    s = go2_run(periodic((0.0, 0.0, 0.075, 0.075)))
    assert offsets(s)["front_vs_hind"] == pytest.approx(0.25)
    assert s["gait"]["pattern"] == "other"


def test_a_bound_whose_front_feet_land_apart_is_no_bound():
    s = go2_run(periodic((0.0, 0.045, 0.15, 0.15)))
    assert offsets(s)["front"] == pytest.approx(0.15) and offsets(s)["hind"] == 0.0
    assert s["gait"]["pattern"] != "bound"


# ----------------------------------------------------------------------------- pronk
def test_a_pronk_and_its_lift_off_spread():
    # All four 5 ms after one another, stance 0.15 s: a flight of 135 ms each stride.
    s = go2_run(periodic((0.0, 0.005, 0.01, 0.015), stance_s=0.15))
    assert s["gait"]["pattern"] == "pronk"
    assert s["hops"] == 10   # the last flight runs to the end
    assert all(f["duration_s"] == pytest.approx(0.135) for f in s["flights"])
    assert all(f["liftoff_spread_s"] == pytest.approx(0.015) for f in s["flights"])
    assert all(f["touchdown_spread_s"] == pytest.approx(0.015) for f in s["flights"][:-1])
    assert s["flights"][-1]["touchdown_spread_s"] is None   # not landed when the run ends
    assert offsets(s)["all"] == pytest.approx(0.025)   # pairs 5, 10 and 15 ms apart: the median's two middle ones
    assert s["gait"]["longest_unloaded_s"]["all"] == pytest.approx(0.135)
    assert "lift-off spread   15 ms median, 15 max" in format_summary(s)


def test_feet_leaving_25_ms_apart_have_a_25_ms_spread():
    s = go2_run(periodic((0.0, 0.025, 0.01, 0.02), stance_s=0.15))
    assert s["hops"] == 10
    assert max(f["liftoff_spread_s"] for f in s["flights"]) == pytest.approx(0.025)


def test_a_trot_has_no_flights_so_no_pronk():
    s = go2_run(periodic((0.0, 0.15, 0.15, 0.0), stance_s=0.16))
    assert s["hops"] == 0 and s["gait"]["pattern"] == "trot"
    assert s["gait"]["longest_unloaded_s"]["all"] == 0.0


# ----------------------------------------------------------------------------- rear
def stand_with(unloaded: dict) -> np.ndarray:
    """All four loaded (40 N) but for {contact: [(start_s, stop_s)]} unloaded."""
    normal = np.full((N, 4), 40.0)
    for k, spans in unloaded.items():
        for a, b in spans:
            normal[round(a / DT):round(b / DT), k] = 0.0
    return normal


def test_a_rear_unloads_the_front_for_0_6_s():
    s = go2_run(stand_with({FL: [(1.0, 1.6)], FR: [(0.98, 1.62)]}))
    longest = s["gait"]["longest_unloaded_s"]
    assert longest["front"] == pytest.approx(0.6) and longest["hind"] == 0.0
    assert longest["left"] == 0.0 and longest["all"] == 0.0
    assert s["gait"]["support"]["hind_only"] == pytest.approx(0.6 / 3)


def test_a_front_foot_touching_down_midway_breaks_the_rear():
    s = go2_run(stand_with({FL: [(1.0, 1.6)], FR: [(1.0, 1.3), (1.31, 1.6)]}))
    assert s["gait"]["longest_unloaded_s"]["front"] == pytest.approx(0.3)


# ----------------------------------------------------------------------------- turn
def test_the_yaw_rate_over_the_last_two_seconds(tmp_path):
    # go2's file names its yaw joint (the summary reads it as it reads pitch and roll).
    t = np.arange(N) * DT
    yaw = np.where(t < 1.0, 0.0, 0.5 * (t - 1.0))   # still for 1 s, then turning at 0.5 rad/s
    s = go2_run(stand_with({}), yaw=yaw)
    assert s["yaw_rate_last_2s_rad_s"] == pytest.approx(0.5, rel=1e-3)
    assert s["attitude_rad"]["yaw"] == pytest.approx({"min": 0.0, "max": 0.5 * 1.999})
    assert "mean rate +0.500 rad/s" in format_summary(s)
    # A robot file that names no yaw joint: no yaw figures.
    robot_file = tmp_path / "go2_no_yaw.py"
    mjcf = Path(GO2.robot_spec.file).parent / GO2.robot_spec.mjcf
    robot_file.write_text("import dataclasses\nfrom ciddp.planner.robots.go2 import ROBOT as GO2\n"
                          f"ROBOT = dataclasses.replace(GO2, name='go2_no_yaw', yaw=None, mjcf={str(mjcf.resolve())!r})\n")
    scenario = load_scenario("go2_stand", overrides=[f"robot={str(robot_file)!r}"])
    plain = go2_run(stand_with({}), scenario, yaw=yaw)
    assert plain["yaw_rate_last_2s_rad_s"] is None and plain["attitude_rad"]["yaw"] is None


# ----------------------------------------------------------------------------- rate and horizon
def test_the_summary_says_the_rate_and_horizon_it_ran_at():
    s = go2_run(stand_with({}))
    assert (s["mpc_rate_hz"], s["horizon"], s["planner_dt_s"]) == (40.0, 25, 0.02)
    assert math.isclose(s["horizon"] * s["planner_dt_s"], 0.5)
    assert s["gait"]["pattern"] == "stand"


@pytest.mark.parametrize("name, rate_hz, horizon, dt", [
    ("hop_in_place", 200.0, 50, 0.005), ("cartpole_swingup", 100.0, 100, 0.01),
    ("quadruped_stand", 100.0, 40, 0.01), ("hopper3d_in_place", 100.0, 60, 0.01)])
def test_every_robot_s_summary_says_its_rate_and_horizon(name, rate_hz, horizon, dt):
    scenario = load_scenario(name)
    s = summarize(Trace.for_run(scenario, capacity_plant=1, capacity_mpc=1), scenario)
    assert (s["mpc_rate_hz"], s["horizon"], s["planner_dt_s"]) == (rate_hz, horizon, dt)
    # another rate and horizon, set as a sweep's axis would
    changed = load_scenario(name, overrides=[f"mpc.rate_hz={rate_hz / 2}", f"mpc.horizon={horizon // 2}"])
    s = summarize(Trace.for_run(changed, capacity_plant=1, capacity_mpc=1), changed)
    assert (s["mpc_rate_hz"], s["horizon"]) == (rate_hz / 2, horizon // 2)


def test_the_last_two_seconds_are_the_whole_of_a_shorter_run_and_only_the_end_of_a_longer_one():
    # 1.5 s of trot: last_2s is the whole run's
    short = go2_run(periodic((0.0, 0.15, 0.15, 0.0), n=1500))
    assert short["gait"]["last_2s"]["pattern"] == short["gait"]["pattern"] == "trot"
    assert short["gait"]["last_2s"]["touchdown_offset_strides"] == offsets(short)
    # 1 s of a pace, then 2 s of trot: the run is no pattern as a whole, its last 2 s a trot
    normal = np.concatenate([periodic((0.0, 0.15, 0.0, 0.15), n=1000), periodic((0.0, 0.15, 0.15, 0.0), n=2000)])
    s = go2_run(normal)
    assert s["gait"]["pattern"] == "other" and s["gait"]["last_2s"]["pattern"] == "trot"


# ----------------------------------------------------------------------------- as sweep criteria
def criteria_pass(conditions: list[str], summary: dict) -> bool:
    from ciddp.controller.conditions import Condition, judge
    return judge([Condition(text) for text in conditions], summary)["success"]


TROT = ["gait.touchdown_offset_strides.front_left_diagonal <= 0.1",
        "gait.touchdown_offset_strides.front_right_diagonal <= 0.1",
        "abs(gait.touchdown_offset_strides.diagonal_vs_diagonal - 0.5) <= 0.15"]
BOUND = ["gait.touchdown_offset_strides.front <= 0.1", "gait.touchdown_offset_strides.hind <= 0.1",
         "abs(gait.touchdown_offset_strides.front_vs_hind - 0.5) <= 0.2",
         "gait.support.front_only > 0", "gait.support.hind_only > 0"]
PRONK = ["count(flights.duration_s > 0) >= 5", "max(flights.liftoff_spread_s) <= 0.02"]
REAR = ["gait.longest_unloaded_s.front >= 0.5"]


def test_the_go2_criteria_are_sweep_conditions_that_tell_the_gaits_from_their_near_misses():
    trot, bound = go2_run(periodic((0.0, 0.15, 0.16, 0.01))), go2_run(periodic((0.0, 0.01, 0.15, 0.16)))
    assert criteria_pass(TROT, trot) and not criteria_pass(TROT, bound)
    assert criteria_pass(BOUND, bound) and not criteria_pass(BOUND, trot)
    assert not criteria_pass(TROT, go2_run(periodic((0.0, 0.15, 0.15, 0.045))))    # a diagonal 0.15 apart
    assert not criteria_pass(BOUND, go2_run(periodic((0.0, 0.0, 0.06, 0.06))))     # ends 0.2 apart
    assert criteria_pass(PRONK, go2_run(periodic((0.0, 0.005, 0.01, 0.015), stance_s=0.15)))
    assert not criteria_pass(PRONK, go2_run(periodic((0.0, 0.025, 0.01, 0.02), stance_s=0.15)))
    assert not criteria_pass(PRONK, trot)                                           # no flights
    assert criteria_pass(REAR, go2_run(stand_with({FL: [(1.0, 1.6)], FR: [(0.98, 1.62)]})))
    assert not criteria_pass(REAR, go2_run(stand_with({FL: [(1.0, 1.6)], FR: [(1.0, 1.3), (1.31, 1.6)]})))
