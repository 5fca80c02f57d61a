"""The run summary on synthetic traces whose numbers are worked out by hand."""

import json
import math

import numpy as np
import pytest

from ciddp.controller.scenario import load_scenario
from ciddp.controller.summary import format_summary, summarize
from ciddp.controller.trace import Trace

HOPPER = load_scenario("hop_in_place")
CARTPOLE = load_scenario("cartpole_swingup")
PLAN_N = 3


def make_trace(x, plant_dt, *, u=None, foot_height=None, force=None, x_ref=None, mpc=None) -> Trace:
    """A Trace with the given plant-rate arrays; MPC arrays from `mpc` (dict) or five dummy updates.

    force: the normal force [T, K] (N) on each contact (default: 20 N, loaded throughout);
    foot_height [T, K] (m; default 0).
    """
    x = np.asarray(x, dtype=float)
    n, nx = x.shape
    nu, K = {8: (2, 1), 14: (4, 2)}.get(nx, (1, 0))
    mpc = mpc or {"solve_ms": [1.0] * 5, "mpc_t": [0.0] * 5, "wall_s": [0.0] * 5, "failed": [False] * 5}
    m = len(mpc["solve_ms"])
    contact_force = np.zeros((n, K, 2))
    contact_force[:, :, 0] = 20.0 if force is None else np.asarray(force, dtype=float).reshape(n, K)
    return Trace.from_arrays(
        plant_dt, 5 * plant_dt,
        t=np.arange(n) * plant_dt, x=x,
        u=np.zeros((n, nu)) if u is None else np.asarray(u, dtype=float),
        force=contact_force,
        contact_height=(np.zeros((n, K)) if foot_height is None
                        else np.asarray(foot_height, dtype=float).reshape(n, K)),
        x_ref=x.copy() if x_ref is None else np.asarray(x_ref, dtype=float),
        mpc_t=mpc["mpc_t"], cost=np.zeros(m), iterations=np.ones(m, dtype=np.int64), alpha=np.ones(m),
        regularization=np.zeros(m), solve_ms=mpc["solve_ms"], failed=np.asarray(mpc["failed"], dtype=bool),
        wall_s=mpc["wall_s"], X_plan=np.zeros((m, PLAN_N + 1, nx)), U_plan=np.zeros((m, PLAN_N, nu)),
        impulse_plan=np.zeros((m, PLAN_N, K, 2)))


def standing(n):
    x = np.zeros((n, 8))
    x[:, 1], x[:, 3] = 0.3, 0.3
    return x


# ----------------------------------------------------------------------------- hopper, 20 steps of 10 ms
# step:          0-3   4-7   8    9      10-11   12-13   14-16      17-19
# normal force:  50    0     50   0      50      0.5     3          0      (N)
# loaded (>=1N): yes   -     yes  -      yes     -       yes        -
# flight?        -     4 st. -    1 st.  -       2 st.   -          3 st. (to the end)
#                      yes        short          yes                yes
# the foot's swings: 4-7, touching down at 8 (> 5 N); 12-19, never touching down:
# 3 N (loaded, but not above 5 N) at 14-16 does not end it.
FORCE = [50.0] * 4 + [0.0] * 4 + [50.0, 0.0] + [50.0] * 2 + [0.5] * 2 + [3.0] * 3 + [0.0] * 3
FOOT = ([0.0] * 4 + [0.02, 0.05, 0.04, 0.01] + [0.0, 0.005] + [-0.003] * 2 + [0.01, 0.03]
        + [0.0] * 3 + [0.1, 0.2, 0.15])


@pytest.fixture
def hopping():
    x = standing(20)
    x[6, 1] = 0.55     # apex of flight 1 (steps 4-7, states 4..8)
    x[14, 1] = 0.42    # flight 2 (steps 12-13): the state after its last step is 14
    x[18, 1] = 0.61    # flight 3 (steps 17-19)
    x[0, 0], x[-1, 0] = 0.1, 0.35
    u = np.zeros((20, 2))
    u[0] = (10.0, 0.0)                # hip torque at its limit
    u[1] = (0.0, -80.0)               # leg force at its (negative) limit
    u[2] = (10.0 - 1e-10, 0.0)        # within 1e-9 of the limit: saturated
    u[3] = (9.99, 79.9)               # close, but not saturated
    mpc = {"solve_ms": [5.0, 1.0, 4.0, 2.0, 3.0], "mpc_t": [0.0, 0.04, 0.08, 0.12, 0.16],
           "wall_s": [0.0, 0.02, 0.04, 0.06, 0.08], "failed": [False, True, False, True, False]}
    return make_trace(x, 0.01, u=u, foot_height=FOOT, force=FORCE, mpc=mpc)


def test_flights_hops_and_times(hopping):
    s = summarize(hopping, HOPPER)
    assert s["hops"] == 3
    starts = [f["start_s"] for f in s["flights"]]
    assert starts == pytest.approx([0.04, 0.12, 0.17])  # t of the first unloaded step
    assert [f["duration_s"] for f in s["flights"]] == pytest.approx([0.04, 0.02, 0.03])
    assert [f["apex_m"] for f in s["flights"]] == pytest.approx([0.55, 0.42, 0.61])
    assert s["duration_s"] == pytest.approx(0.20)
    assert s["flight_time_s"] == pytest.approx(0.09)
    assert s["stance_time_s"] == pytest.approx(0.11)  # short lifts count as stance


def test_penetration_drift_saturation(hopping):
    s = summarize(hopping, HOPPER)
    assert s["max_penetration_m"] == pytest.approx(0.003)
    assert s["x_drift_m"] == pytest.approx(0.25)
    assert s["saturation_fraction"] == pytest.approx(3 / 20)


def test_mpc_statistics(hopping):
    s = summarize(hopping, HOPPER)
    assert s["solve_ms"] == pytest.approx({"p50": 3.0, "p95": 4.8, "max": 5.0})  # linear percentiles
    assert s["real_time_factor"] == pytest.approx(0.16 / 0.08)
    assert (s["failed_updates"], s["updates"]) == (2, 5)


def test_identity_keys_and_json(hopping):
    s = summarize(hopping, HOPPER, interrupted=True)
    assert (s["scenario"], s["robot"], s["plant"], s["seed"], s["interrupted"]) == (
        "hop_in_place", "hopper", "mujoco", 0, True)
    assert "upright_at_s" not in s  # the hopper has no goal
    # Swings: steps 4-7 (touching down at 8) and 12-19 (the 3 N at 14-16 is not a touchdown).
    # Stance (loaded, >= 1 N): steps 0-3, 8, 10-11, 14-16: 10 of 20.
    # Clearance: the highest foot of each swing, 0.05 and 0.2 m.
    assert s["contacts"] == {"foot": {"touchdowns": 1, "stance_fraction": 0.5, "swings": 2,
                                      "longest_swing_s": pytest.approx(0.08),
                                      "clearance_m": {"median": pytest.approx(0.125), "max": 0.2}}}
    assert s["base_height_m"] == {"min": 0.3, "max": 0.61} and s["fell"] is False and s["pitch_rad"] is None
    again = json.loads(json.dumps(s, allow_nan=False))
    assert again == s
    assert summarize(hopping, HOPPER, interrupted=True) == s  # a pure function


def test_the_trace_can_say_it_was_interrupted(hopping):
    hopping.interrupted = True
    assert summarize(hopping, HOPPER)["interrupted"] is True


def test_a_loaded_foot_means_no_hops_whatever_its_height():
    trace = make_trace(standing(50), 0.001, foot_height=np.full(50, 0.05), force=np.full(50, 1.0))
    s = summarize(trace, HOPPER)
    assert s["hops"] == 0 and s["flights"] == [] and s["flight_time_s"] == 0.0
    assert s["stance_time_s"] == pytest.approx(0.05) and s["max_penetration_m"] == 0.0
    assert s["contacts"]["foot"]["touchdowns"] == 0 and s["gait"]["pattern"] == "stand"


def test_a_flight_just_shorter_than_20_ms_is_not_a_hop():
    force = np.full(100, 30.0)
    force[10:29] = 0.99   # 19 steps of 1 ms below 1 N
    force[50:70] = 0.0    # 20 steps: a hop
    s = summarize(make_trace(standing(100), 0.001, force=force), HOPPER)
    assert s["hops"] == 1 and s["flights"][0]["duration_s"] == pytest.approx(0.02)
    assert s["contacts"]["foot"]["touchdowns"] == 1 and s["contacts"]["foot"]["swings"] == 1


def test_tracking_rms_uses_the_configuration_only():
    x = standing(10)
    x_ref = x.copy()
    x_ref[:5, 0] += 0.3
    x_ref[:5, 1] += 0.4          # ||q - q_ref|| = 0.5 on half the steps
    x_ref[:, 4] += 100.0         # a velocity error, which tracking ignores
    s = summarize(make_trace(x, 0.01, foot_height=np.zeros(10), x_ref=x_ref), HOPPER)
    assert s["tracking_rms"] == pytest.approx(math.sqrt(0.5 * 0.25))


def test_real_time_factor_needs_wall_time():
    s = summarize(make_trace(standing(10), 0.01, foot_height=np.zeros(10)), HOPPER)
    assert s["real_time_factor"] is None  # the dummy updates report wall_s = 0


def test_an_empty_trace_is_summarised_without_error():
    s = summarize(Trace(8, 2, PLAN_N, 0.001, 0.005, n_contacts=1), HOPPER, interrupted=True)
    assert s["duration_s"] == 0 and s["hops"] == 0 and s["updates"] == 0
    assert s["tracking_rms"] is None and s["solve_ms"] is None and s["x_drift_m"] is None
    text = format_summary(s)
    assert "INTERRUPTED" in text and "0 of 0" in text


# ----------------------------------------------------------------------------- cart-pole, 40 steps of 0.1 s
def cartpole_states(theta, x):
    states = np.zeros((len(theta), 4))
    states[:, 0], states[:, 1] = x, theta
    return states


def test_upright_interval_needs_a_second_and_wraps_the_angle():
    theta = np.zeros(40)
    x = np.zeros(40)
    theta[10:15] = math.pi + 0.05      # 0.5 s upright: too short, and not at the end
    theta[15] = math.pi + 0.2          # out of the 0.1 rad band
    theta[16:28] = -math.pi + 0.05     # 1.2 s upright the other way round
    x[16:28] = 0.05
    theta[28], x[28] = math.pi, 0.2    # upright angle, but the cart is off centre
    theta[29:40] = 3 * math.pi - 0.02  # 1.1 s, upright after another full turn
    s = summarize(make_trace(cartpole_states(theta, x), 0.1), CARTPOLE)
    assert s["upright_at_s"] == pytest.approx(1.6)
    assert s["upright_held_s"] == pytest.approx(1.2)
    assert s["hops"] is None and s["flights"] is None and s["max_penetration_m"] is None


def test_upright_until_the_end_counts_even_if_short():
    theta = np.zeros(40)
    theta[35:] = math.pi
    s = summarize(make_trace(cartpole_states(theta, np.zeros(40)), 0.1), CARTPOLE)
    assert s["upright_at_s"] == pytest.approx(3.5) and s["upright_held_s"] == pytest.approx(0.5)


def test_never_upright():
    s = summarize(make_trace(cartpole_states(np.zeros(40), np.zeros(40)), 0.1), CARTPOLE)
    assert s["upright_at_s"] is None and s["upright_held_s"] == 0.0
    assert "never" in format_summary(s)


def test_cartpole_saturation_uses_its_force_limit():
    u = np.zeros((10, 1))
    u[:4] = 30.0                       # the cart-pole's limit is 30 N
    u[4] = 29.0
    s = summarize(make_trace(cartpole_states(np.zeros(10), np.zeros(10)), 0.1, u=u), CARTPOLE)
    assert s["saturation_fraction"] == pytest.approx(0.4)


# ----------------------------------------------------------------------------- text
def test_format_summary_shows_the_numbers(hopping):
    text = format_summary(summarize(hopping, HOPPER))
    for expected in ("hop_in_place", "hops              3", "0.550 0.420 0.610", "0.090 s / 0.110 s", "gait              hop",
                     "3.0 mm", "15.0 %", "p50 3.00", "p95 4.80", "max 5.00", "2.0x", "2 of 5",
                     "+0.2500 m"):
        assert expected in text, (expected, text)
    assert "INTERRUPTED" not in text and "upright" not in text


def test_format_summary_cartpole():
    theta = np.zeros(40)
    theta[20:] = math.pi
    text = format_summary(summarize(make_trace(cartpole_states(theta, np.zeros(40)), 0.1), CARTPOLE))
    assert "upright at        2.000 s (held 2.000 s)" in text
    assert "hops" not in text and "penetration" not in text


def test_format_summary_abbreviates_many_apexes():
    force = np.tile(np.r_[np.full(30, 40.0), np.zeros(30)], 10)
    x = standing(600)
    x[-10, 1] = 0.7
    text = format_summary(summarize(make_trace(x, 0.001, force=force), HOPPER))
    assert "hops              10" in text and "... (max 0.700)" in text


# ----------------------------------------------------------------------------- through a log
def test_replay_from_a_log_gives_the_same_summary(hopping, tmp_path):
    """The promise of this module: the log carries enough to recompute the summary exactly."""
    from ciddp.controller import log
    from ciddp.controller.scenario import read_files, scenario_from_dict, scenario_to_dict
    path = tmp_path / "run.rrd"
    logger = log.RunLogger(path, scenario=scenario_to_dict(HOPPER), files=read_files(HOPPER))
    logger.start(hopping)
    logger.update(hopping, 0.1)
    logger.close(hopping)
    summary = summarize(hopping, HOPPER)
    logger.write_summary(summary)
    run = log.read_run(path)
    scenario = scenario_from_dict(run.scenario_dict, source=str(path))
    assert scenario == HOPPER
    assert summarize(run.trace, scenario, interrupted=run.interrupted) == summary
    assert run.summary == summary


def test_final_x_and_mean_velocity_over_the_last_two_seconds():
    # 3 s at 10 ms: x = 0 until 0.5 s, then 0.5 m/s; the last 2 s (0.99 .. 2.99) are all moving
    t = np.arange(300) * 0.01
    x = standing(300)
    x[:, 0] = np.where(t < 0.5, 0.0, 0.5 * (t - 0.5))
    s = summarize(make_trace(x, 0.01), HOPPER)
    assert s["x_final_m"] == pytest.approx(1.245)
    assert s["x_velocity_last_2s_mps"] == pytest.approx(0.5)
    shorter = summarize(make_trace(x[:150], 0.01), HOPPER)  # 1.5 s: the whole run is the window
    assert shorter["x_velocity_last_2s_mps"] == pytest.approx(0.5 * 0.99 / 1.49)
    assert "mean x velocity +0.500 m/s over the last 2 s)" in format_summary(s)
    assert "mean x velocity +0.332 m/s over the whole run (1.50 s))" in format_summary(shorter)


# ----------------------------------------------------------------------------- quadruped: two contacts
QUADRUPED = load_scenario("quadruped_stand")
FRONT, HIND = 0, 1  # the quadruped's contact order


def quadruped_states(n, pitch=None):
    x = np.tile(np.asarray(QUADRUPED.robot_spec.standing, dtype=float), (n, 1))
    if pitch is not None:
        x[:, QUADRUPED.robot_spec.joint_index("pitch")] = pitch
    return x


def two_feet(n, front_off=(), hind_off=(), loaded=20.0):
    """Normal forces [n, 2]: `loaded` N except in the given (start, stop) step ranges, 0 there."""
    force = np.full((n, 2), loaded)
    for k, ranges in ((FRONT, front_off), (HIND, hind_off)):
        for a, b in ranges:
            force[a:b, k] = 0.0
    return force


def test_one_foot_in_the_air_is_not_a_flight():
    # The front foot is off for 50 ms, the hind for 50 ms, overlapping by exactly 20 ms (steps 40-59).
    force = two_feet(100, front_off=[(10, 60)], hind_off=[(40, 90)])
    s = summarize(make_trace(quadruped_states(100), 0.001, force=force), QUADRUPED)
    assert s["hops"] == 1
    assert s["flights"][0]["start_s"] == pytest.approx(0.040)
    assert s["flights"][0]["duration_s"] == pytest.approx(0.020)
    assert s["flight_time_s"] == pytest.approx(0.020)
    front_only = two_feet(100, front_off=[(10, 90)])
    s = summarize(make_trace(quadruped_states(100), 0.001, force=front_only), QUADRUPED)
    assert s["hops"] == 0 and s["flights"] == []
    assert s["contacts"]["front"]["touchdowns"] == 1 and s["contacts"]["hind"]["touchdowns"] == 0
    assert s["contacts"]["front"]["stance_fraction"] == pytest.approx(0.2)
    assert s["contacts"]["hind"]["stance_fraction"] == 1.0


@pytest.mark.parametrize("pitch, fell", [(-1.2, True), (1.2, True), (-0.5, False), (0.5, False)])
def test_falling_nose_down_is_a_fall(pitch, fell):
    # The pitch ramps from 0 to `pitch`; the quadruped's fall_pitch is 1 rad either way.
    n = 50
    x = quadruped_states(n, pitch=np.linspace(0.0, pitch, n))
    s = summarize(make_trace(x, 0.01), QUADRUPED)
    assert s["pitch_rad"]["min"] == pytest.approx(min(0.0, pitch))
    assert s["fell"] is fell


def periodic_forces(n, dt, stride_s, stance_s, offsets_s, loaded=30.0):
    """Normal forces [n, K]: contact k loaded for stance_s from each offsets_s[k] + i * stride_s."""
    steps = np.arange(n)
    stride, stance = round(stride_s / dt), round(stance_s / dt)  # whole steps: no rounding at the edges
    return np.stack([np.where(np.mod(steps - round(o / dt), stride) < stance, loaded, 0.0)
                     for o in offsets_s], axis=1)


@pytest.mark.parametrize("hind_offset_s, pattern, phase", [
    (0.100, "bound", 0.5),    # the hind foot lands half a stride after the front
    (0.005, "pronk", 0.025),  # together, front-led by 5 ms
    (0.040, "other", 0.2),    # neither together nor alternating
])
def test_gait_table_names_what_the_forces_show(hind_offset_s, pattern, phase):
    n, dt = 1200, 0.001
    force = periodic_forces(n, dt, 0.2, 0.08, (0.0, hind_offset_s))
    s = summarize(make_trace(quadruped_states(n), dt, force=force), QUADRUPED)
    g = s["gait"]
    assert g["stride_s"] == pytest.approx(0.2)
    assert g["pattern"] == pattern
    assert g["contacts"]["front"]["phase"] == pytest.approx(0.0, abs=1e-9)
    assert g["contacts"]["hind"]["phase"] == pytest.approx(phase)
    assert g["contacts"]["hind"]["phase_coherence"] == pytest.approx(1.0)
    for name in ("front", "hind"):
        assert g["contacts"][name]["duty_factor"] == pytest.approx(0.4, abs=0.02)
        # 6 strides: the first stance of each foot starts the run or follows its first swing
        assert s["contacts"][name]["touchdowns"] in (5, 6)
    assert json.loads(json.dumps(g)) == g


def test_a_foot_that_lands_once_makes_no_pattern():
    # A rear: the front foot lifts once and lands in phase with one of the hind foot's hops.
    force = periodic_forces(1200, 0.001, 0.2, 0.08, (0.0, 0.0))
    force[100:1000, FRONT] = 0.0
    s = summarize(make_trace(quadruped_states(1200), 0.001, force=force), QUADRUPED)
    assert s["contacts"]["front"]["touchdowns"] == 1 and s["gait"]["contacts"]["front"]["phase"] is not None
    assert s["gait"]["pattern"] == "other"


def test_a_phase_near_one_is_near_zero():
    # The hind foot lands 5 ms before the front: phase 0.975, in phase with 0 on the circle.
    force = periodic_forces(1200, 0.001, 0.2, 0.08, (0.0, 0.195))
    s = summarize(make_trace(quadruped_states(1200), 0.001, force=force), QUADRUPED)
    assert s["gait"]["contacts"]["hind"]["phase"] == pytest.approx(0.975)
    assert s["gait"]["pattern"] == "pronk"


def test_a_standing_quadruped_is_a_stand():
    s = summarize(make_trace(quadruped_states(300), 0.001), QUADRUPED)
    assert s["gait"]["pattern"] == "stand" and s["gait"]["stride_s"] is None
    assert all(c["touchdowns"] == 0 and c["stance_fraction"] == 1.0 and c["clearance_m"] is None
               for c in s["contacts"].values())
    assert "gait              stand" in format_summary(s)


def test_the_layout_comes_from_the_standing_pose():
    from ciddp.controller.gait import contact_layout
    layout = contact_layout(QUADRUPED.robot_spec)
    assert layout["front"] == [True, False] and layout["left"] is None
    assert layout["x"][FRONT] > layout["x"][HIND]
    assert contact_layout(HOPPER.robot_spec)["front"] == [False]


def test_trot_and_pace_need_sides():
    from ciddp.controller.gait import gait_pattern
    # Four contacts: front-left, front-right, hind-left, hind-right.
    layout = {"front": [True, True, False, False], "left": [True, False, True, False]}
    swings, one = [3] * 4, [1.0] * 4
    assert gait_pattern([0.0, 0.5, 0.5, 0.0], one, swings, 0, layout) == "trot"
    assert gait_pattern([0.0, 0.5, 0.0, 0.5], one, swings, 0, layout) == "pace"
    assert gait_pattern([0.0, 0.0, 0.5, 0.5], one, swings, 0, layout) == "bound"
    assert gait_pattern([0.0, 0.05, 0.02, 0.97], one, swings, 2, layout) == "pronk"
    assert gait_pattern([0.0, 0.25, 0.5, 0.75], one, swings, 0, layout) == "other"
    assert gait_pattern([0.0, 0.5, 0.5, 0.0], [1.0, 1.0, 1.0, 0.2], swings, 0, layout) == "other"
    # Two touchdowns of one contact are too few to call a stride pattern.
    assert gait_pattern([0.0, 0.5, 0.5, 0.0], one, swings, 0, layout, [3, 3, 3, 2]) == "other"
    planar = {"front": [True, True, False, False], "left": None}
    assert gait_pattern([0.0, 0.5, 0.5, 0.0], one, swings, 0, planar) == "other"


def test_a_single_contact_hops_only_with_flights():
    from ciddp.controller.gait import gait_pattern
    layout = {"front": [False], "left": None}
    assert gait_pattern([0.0], [1.0], [4], 4, layout) == "hop"
    assert gait_pattern([None], [None], [0], 0, layout) == "stand"


def test_support_fractions_say_which_end_is_loaded():
    # 1000 steps: both loaded 0-199, front only 200-499 (hind off), none 500-549, hind only 550-899
    # (front off from 500), both again 900-999.
    force = two_feet(1000, front_off=[(500, 900)], hind_off=[(200, 550)])
    s = summarize(make_trace(quadruped_states(1000), 0.001, force=force), QUADRUPED)
    support = s["gait"]["support"]
    assert support == pytest.approx({"front_only": 0.3, "hind_only": 0.35, "both": 0.3, "none": 0.05})
    assert sum(support.values()) == pytest.approx(1.0)
    assert "front only 30 %, hind only 35 %, both 30 %, none 5 %" in format_summary(s)
    # A force between 0 and LOADED_N is unloaded: the front foot at 0.5 N leaves the hind alone.
    force[:, FRONT] = 0.5
    assert summarize(make_trace(quadruped_states(1000), 0.001, force=force),
                     QUADRUPED)["gait"]["support"]["hind_only"] == pytest.approx(0.65)


def test_a_bound_has_front_only_and_hind_only_support():
    # Alternating stances of 0.12 s in a 0.2 s stride, half a stride apart: each end alone 40 % of
    # the time, both 20 % (the overlaps), never none.
    n, dt = 1200, 0.001
    force = periodic_forces(n, dt, 0.2, 0.12, (0.0, 0.1))
    s = summarize(make_trace(quadruped_states(n), dt, force=force), QUADRUPED)
    assert s["gait"]["pattern"] == "bound"
    assert s["gait"]["support"] == pytest.approx({"front_only": 0.4, "hind_only": 0.4, "both": 0.2, "none": 0.0})


def test_a_single_foot_has_no_support_fractions():
    from ciddp.controller.gait import support_fractions
    assert support_fractions(np.ones((10, 1)), {"front": [False], "left": None}) is None
    assert support_fractions(np.ones((0, 2)), {"front": [True, False], "left": None}) is None


# ----------------------------------------------------------------------------- periodicity
def test_repeat_period_finds_a_known_period_and_none_where_there_is_none():
    from ciddp.controller.gait import repeat_period
    rng = np.random.default_rng(0)
    orbit = np.array([0.49, 0.485, 0.42, 0.50, 0.47])
    noisy = np.tile(orbit, 6) + rng.uniform(-0.002, 0.002, 30)   # pairs differ by < 4 mm
    assert repeat_period(noisy, 0.005) == 5
    assert repeat_period(noisy, 0.001) is None                 # the noise is above this tolerance
    assert repeat_period(np.full(8, 0.3), 0.005) == 1
    assert repeat_period(rng.uniform(0.4, 0.5, 40), 0.005) is None
    # The hopper's stutter (hop_in_place, 10 s): the low hop every 6, 5, 5, 5, 6 hops is no orbit
    slipped = np.concatenate([[0.49] * (n - 1) + [0.42] for n in (6, 5, 5, 5, 6)])
    assert repeat_period(slipped, 0.005) is None
    # A slow drift is no orbit, though each apex is within 5 mm of the next (hop in place's
    # second half over 3 s, seed 0): 0.496 to 0.486 m
    assert repeat_period([0.496, 0.491, 0.489, 0.487, 0.486], 0.005) is None
    assert repeat_period([0.496, 0.491, 0.489, 0.487, 0.486], 0.011) == 1
    # One repetition is not an orbit: a period needs two whole periods in the sequence
    assert repeat_period([0.1, 0.2, 0.3, 0.1, 0.2], 0.005) is None


def test_periodicity_reads_the_second_half_only():
    from ciddp.controller.gait import periodicity
    # A transient (growing apexes) in the first 5 s, then a period-2 orbit of apexes
    times = np.arange(40) * 0.25
    apexes = np.where(times < 5.0, 0.3 + 0.01 * np.arange(40), np.where(np.arange(40) % 2, 0.45, 0.50))
    touchdowns = [times + 0.2]
    p = periodicity(apexes, times, touchdowns, 10.0)
    assert p["period_strides"] == 2 and p["period_source"] == "apex"
    assert p["stride_cv"] == pytest.approx(0.0, abs=1e-9)
    assert periodicity(apexes, times, touchdowns, 4.0)["period_strides"] is None  # all of it is the transient


def test_the_summary_reports_a_stride_that_alternates():
    # A bound without flights whose stride alternates 0.18 s / 0.22 s: period 2 in the
    # touchdown intervals, coefficient of variation 0.02 / 0.2 = 0.1.
    dt, n = 0.001, 4000
    starts = np.cumsum([0] + [180, 220] * 10)
    force = np.zeros((n, 2))
    for s0 in starts[starts < n]:
        force[s0:s0 + 130, FRONT] = 30.0
        force[(s0 + 90) % n:(s0 + 90) % n + 130, 1 - FRONT] = 30.0
    force[:90, 1 - FRONT] = 30.0
    s = summarize(make_trace(quadruped_states(n), dt, force=force), QUADRUPED)
    g = s["gait"]
    assert s["hops"] == 0
    assert g["period_source"] == "touchdown_interval" and g["period_strides"] == 2
    assert g["stride_cv"] == pytest.approx(0.1, abs=0.005)
    assert "period 2 strides" in format_summary(s)


def test_a_standing_quadruped_has_no_orbit():
    s = summarize(make_trace(quadruped_states(300), 0.001), QUADRUPED)
    assert s["gait"]["period_strides"] is None and s["gait"]["stride_cv"] is None
    assert "orbit" not in format_summary(s)
