"""The planar quadruped: the robot read from mjcf/quadruped.xml, its contact stiffness, its gaits."""

from __future__ import annotations


import mujoco
import numpy as np
import pytest

from ciddp.controller.check_robot import check_robot
from ciddp.controller.plant import MujocoPlant, PlantSettings
from ciddp.planner.robots import load
from samples import sweep_rows

ROBOT = load("quadruped")
NQ = ROBOT.nq
STANDING = np.array(ROBOT.standing)
G = 9.81


def plant(**settings) -> MujocoPlant:
    return MujocoPlant(ROBOT, PlantSettings(**settings), 0)


# ---------------------------------------------------------------------- the robot
def test_the_robot_is_read_from_its_mjcf():
    assert ROBOT.total_mass == pytest.approx(6.0, abs=1e-12)
    assert ROBOT.joint_names == ("x", "z", "pitch", "hip_front", "knee_front", "hip_hind", "knee_hind")
    assert ROBOT.control_names == ("hip_front", "knee_front", "hip_hind", "knee_hind")
    np.testing.assert_array_equal(ROBOT.u_max, [20, 30, 20, 30])
    assert [j.armature for j in ROBOT.joints] == [0, 0, 0, 0.01, 0.01, 0.01, 0.01]  # the motors' rotors
    assert ROBOT.contact_names == ("front", "hind") and all(c.mu == 0.8 for c in ROBOT.contacts)
    assert ROBOT.pitch == "pitch" and ROBOT.base_body == "trunk"
    # Standing: each foot under its hip, its lowest point on the ground, the trunk ~0.33 m up.
    points = {k: v[0] for k, v in ROBOT.points_along(STANDING[None, :NQ]).items()}
    for leg in ("front", "hind"):
        assert abs(points[f"{leg}_foot"][0] - points[f"{leg}_hip"][0]) < 1e-12
        assert abs(points[f"{leg}_contact"][1]) < 1e-12
    assert 0.32 < STANDING[1] < 0.34


def test_dynamics_and_sites_match_mujoco_at_random_configurations():
    # check-robot: masses, inertias, M(q), c(q, qd), every site and the contact Jacobians to 1e-9
    items = check_robot(ROBOT, samples=120, seed=9)
    assert all(item.ok for item in items), [i for i in items if not i.ok]
    p = plant()
    sites = [name for name in ROBOT.point_names if p.map.site(name) >= 0]
    assert set(sites) == set(ROBOT.point_names) - {"front_contact", "hind_contact"}  # the spheres' lowest points
    assert p.model.body_mass.sum() == pytest.approx(6.0, abs=1e-12)


def test_mjcf_options_and_ranges_are_the_tables():
    p = plant()
    m = p.model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    np.testing.assert_array_equal(p.u_max, ROBOT.u_max)
    for joint in ROBOT.joints[3:]:
        assert tuple(m.jnt_range[m.joint(joint.name).id]) == (joint.lower, joint.upper)
    for contact in ROBOT.contacts:
        geom = m.geom(contact.geom)
        assert geom.friction[0] == contact.mu and geom.size[0] == contact.radius == 0.02


def test_nominal_control_holds_the_standing_posture_in_the_planner_model():
    model = ROBOT.model()
    x = STANDING.copy()
    u = np.array(ROBOT.nominal_control)
    for _ in range(100):
        x = model.step(x, u)
    lam, modes = model.impulse(x, u)
    print(f"nominal control {u.round(4).tolist()} N m: normal forces {(lam[:, 0] / model.dt).round(3).tolist()} N")
    assert modes == ("stick", "stick")
    assert np.abs(x - STANDING).max() < 1e-9
    assert lam[:, 0].sum() / model.dt == pytest.approx(ROBOT.total_mass * G, rel=1e-9)
    assert np.abs(lam[:, 1]).max() < 1e-12


# ---------------------------------------------------------------------- contact stiffness
def posture_controller(x, kp=150.0, kd=4.0):
    """Nominal torques plus a PD on the joints towards the standing posture."""
    error = STANDING[3:NQ] - x[3:NQ]
    return np.array(ROBOT.nominal_control) + kp * error - kd * x[NQ + 3:]


def run(p, controller, steps):
    X, C = [p.state()], []
    for _ in range(steps):
        p.step(controller(X[-1]))
        X.append(p.state())
        C.append(p.contact())
    return np.array(X), C


def test_standing_sinks_under_a_millimetre_and_carries_the_weight():
    p = plant()
    X, C = run(p, posture_controller, 1000)
    heights = np.array([c.height for c in C])
    sink_max, sink_steady = -heights.min(), -heights[-500:].mean()
    normal = sum(C[-1].force[:, 0])
    print(f"standing 1 s: sink max {sink_max * 1e6:.1f} um (steady {sink_steady * 1e6:.2f} um), "
          f"normal forces {C[-1].force[:, 0].round(3).tolist()} N (weight {ROBOT.total_mass * G:.3f} N), "
          f"pitch drift {abs(X[:, 2]).max():.2e} rad")
    assert 0 < sink_steady <= sink_max < 1e-3
    assert normal == pytest.approx(ROBOT.total_mass * G, rel=0.01)
    assert np.abs(X[:, 1] - STANDING[1]).max() < 2e-3 and np.abs(X[:, 2]).max() < 0.01


def test_touchdown_penetrates_under_a_centimetre():
    p = plant()
    x0 = STANDING.copy()
    x0[1] += 0.15          # feet 15 cm up: they land at about 1.7 m/s
    p.reset(x0)
    X, C = run(p, posture_controller, 600)
    heights = np.array([c.height for c in C])
    landed = np.array([c.force[:, 0].max() for c in C]).max() > 0
    speed = -X[np.argmax(heights.min(axis=1) < 1e-3), NQ + 1]
    penetration = -heights.min()
    print(f"touchdown from 0.15 m (trunk speed {speed:.2f} m/s at contact): penetration {penetration * 1e3:.2f} mm")
    assert landed and speed > 1.5
    assert 0 < penetration < 1e-2


# ---------------------------------------------------------------------- closed loop: the scenarios' criteria
def run_scenario(name: str):
    """The summary of one scenario file run closed loop, as it is (no log)."""
    from ciddp.controller.experiment import run_experiment
    from ciddp.controller.scenario import load_scenario
    from ciddp.controller.summary import summarize

    scenario = load_scenario(name)
    return summarize(run_experiment(scenario), scenario)


def longest_pitch(summary) -> float:
    return max(abs(summary["pitch_rad"]["min"]), abs(summary["pitch_rad"]["max"]))


@pytest.mark.slow
def test_stand_holds_against_the_two_pushes():
    s = run_scenario("quadruped_stand")
    print(f"stand: pitch {s['pitch_rad']}, x drift {s['x_drift_m']:+.4f} m, contacts {s['contacts']}, "
          f"solve ms {s['solve_ms']}, failed updates {s['failed_updates']}")
    # Both feet loaded throughout, but for the first plant step (0 N on both: the perturbed
    # start's contacts carry load from the second step on): 2999 of 3000 steps, and no swing.
    assert all(c["stance_fraction"] >= 0.999 and c["swings"] == 0 for c in s["contacts"].values())
    assert longest_pitch(s) < 0.1
    assert abs(s["x_drift_m"]) < 0.05
    # One of 300 updates (with the legs' rotor inertia) accepts no step; the next recovers.
    assert not s["fell"] and s["failed_updates"] <= 1


def check_pronk(s):
    """The pronk's criteria: 5 flights (each >= 20 ms with both feet unloaded), one starting after
    2.5 s, |pitch| < 0.3 rad throughout, |x drift| < 5 cm, no fall."""
    print(f"pronk seed {s['seed']}: flights {[(round(f['start_s'], 2), round(f['duration_s'], 3)) for f in s['flights']]}, "
          f"pitch {s['pitch_rad']}, x drift {s['x_drift_m']:+.3f} m, failed updates {s['failed_updates']}")
    assert len(s["flights"]) >= 5 and s["flights"][-1]["start_s"] > 2.5
    assert all(f["duration_s"] >= 0.02 for f in s["flights"])
    assert longest_pitch(s) < 0.3 and not s["fell"]
    assert abs(s["x_drift_m"]) < 0.05


# The gaits are chaotic closed loops: the last bits of any number move a run
# as a new seed does, so their claims are rates, each checked here through
# the sweep file the README quotes, on seeds 0-9. At 75 % per seed, 6 of 10
# fails by chance 8 % of the times the arithmetic moves; a controller that
# meets the criteria on 30 % of the seeds passes 6 of 10 5 % of the time.
SEEDS = 10


def seeds_where(rows: list[dict], holds) -> list[int]:
    return sorted(r["seed"] for r in rows if holds(r))


def exact(row: dict) -> bool:
    return row["model.rho"] == 0.0 and row["model.rho_sep"] == 0.0


@pytest.mark.slow
def test_on_straight_legs_only_the_relaxed_gradient_leaves_the_ground(tmp_path):
    """Kim's claim on the quadruped: from a straight-legged stance the exact contact gradient
    (rho = rho_sep = 0) extends the legs and stays on the ground; the relaxed one leaves it
    (runs/sweeps/quadruped_pronk_straight_legs_gradient.toml: 5 flights is its success)."""
    rows = sweep_rows("quadruped_pronk_straight_legs_gradient", tmp_path)
    relaxed_flies = seeds_where(rows, lambda r: not exact(r) and r["success"] is True)
    # Standing: no flight, both feet loaded at least 95 % of the time, and the trunk risen onto
    # straight legs (not a stall). Not "no touchdown": rising, the hind foot unloads once or twice
    # for 20-34 ms, under a millimetre up (seeds 0-8: loaded 97 %, the front 98-99 %).
    exact_stands = seeds_where(rows, lambda r: exact(r) and r["flights.n"] == 0 and r["base_height_m.max"] > 0.41
                               and r["contacts.front.stance_fraction"] >= 0.95
                               and r["contacts.hind.stance_fraction"] >= 0.95)
    print(f"straight legs: the relaxed gradient flies on seeds {relaxed_flies}, the exact one stands on {exact_stands}")
    assert len(relaxed_flies) >= 6 and len(exact_stands) >= 7


@pytest.mark.slow
def test_with_bent_knees_the_exact_gradient_pronks_too(tmp_path):
    """What the README reports: with the pronk's bent-knee posture extending the legs is a descent
    direction for either gradient, so the exact one leaves the ground as well
    (runs/sweeps/quadruped_pronk_gradient.toml: 5 flights is its success)."""
    rows = sweep_rows("quadruped_pronk_gradient", tmp_path)
    relaxed_flies = seeds_where(rows, lambda r: not exact(r) and r["success"] is True)
    exact_flies = seeds_where(rows, lambda r: exact(r) and r["success"] is True)
    print(f"bent knees: 5 flights on seeds {relaxed_flies} (relaxed), {exact_flies} (exact)")
    assert len(relaxed_flies) >= 7 and len(exact_flies) >= 7


def check_bound(s):
    """The bound's criteria, by the plant's contact forces: gait.pattern "bound" (front and hind
    each in phase with itself, half a stride apart), front-only and hind-only support each >= 5 %
    of the run; 0.35 m/s over the last 2 s, the trunk above 0.15 m, |pitch| < 0.8 rad, no fall."""
    support = s["gait"]["support"]
    print(f"bound seed {s['seed']}: pattern {s['gait']['pattern']}, support {support}, "
          f"mean x velocity {s['x_velocity_last_2s_mps']:.3f} m/s over the last 2 s, "
          f"height {s['base_height_m']}, pitch {s['pitch_rad']}, failed updates {s['failed_updates']}")
    assert s["gait"]["pattern"] == "bound"
    assert support["front_only"] >= 0.05 and support["hind_only"] >= 0.05
    assert s["x_velocity_last_2s_mps"] >= 0.35
    assert s["base_height_m"]["min"] > 0.15 and longest_pitch(s) < 0.8
    assert not s["fell"]


@pytest.mark.slow
@pytest.mark.parametrize("gait", ["pronk", "bound"])
def test_the_gait_meets_its_criteria_on_enough_of_seeds_0_to_9(gait, tmp_path):
    """runs/sweeps/quadruped_<gait>_seeds.toml states check_<gait>'s criteria as its success
    conditions (test_sweep holds the two together); the README gives its rate over 200 seeds.
    The pronk on 6 of 10 (measured: 7; 159 of seeds 0-199); the bound, a bound by the forces
    (gait.pattern, front-only and hind-only support), on 7 of 10 (measured: 10; 196 of seeds 0-199)."""
    met = seeds_where(sweep_rows(f"quadruped_{gait}_seeds", tmp_path), lambda r: r["success"] is True)
    print(f"{gait}: criteria met on seeds {met} of 0-{SEEDS - 1}")
    assert len(met) >= {"pronk": 6, "bound": 7}[gait]


def longest_stretch_above(heights: np.ndarray, clearance: float, dt: float) -> float:
    """The longest run of consecutive samples of heights[T] above clearance, in s."""
    longest = run = 0
    for above in heights > clearance:
        run = run + 1 if above else 0
        longest = max(longest, run)
    return longest * dt


@pytest.mark.slow
def test_rear_lifts_the_front_foot_above_2_cm_for_half_a_second():
    from ciddp.controller.experiment import run_experiment
    from ciddp.controller.scenario import load_scenario
    from ciddp.controller.gait import LOADED_N
    from ciddp.controller.summary import summarize

    scenario = load_scenario("quadruped_rear")
    trace = run_experiment(scenario)
    s = summarize(trace, scenario)
    front = ROBOT.contact_names.index("front")
    up = longest_stretch_above(trace.contact_height[:, front], 0.02, scenario.plant.dt)
    print(f"rear: front foot above 2 cm for {up:.3f} s, pitch {s['pitch_rad']}, contacts {s['contacts']}, "
          f"height {s['base_height_m']}, failed updates {s['failed_updates']}")
    assert up >= 0.5 and s["pitch_rad"]["max"] >= 0.3
    assert not s["fell"]
    # It rears on the hind foot (seeds 0-9: loaded 80-93 % of the run, between 2 and 7 short
    # hops of it) and comes back down on both feet, loaded at the end (all ten).
    assert s["contacts"]["hind"]["stance_fraction"] >= 0.75
    assert np.all(trace.force[-1, :, 0] >= LOADED_N), trace.force[-1]


@pytest.mark.slow
def test_pronk_on_the_perturbed_plant_makes_three_flights_after_one_second():
    s = run_scenario("quadruped_pronk_perturbed")
    print(f"perturbed pronk: flights after 1 s {sum(f['start_s'] > 1.0 for f in s['flights'])}, "
          f"pitch {s['pitch_rad']}, x drift {s['x_drift_m']:+.3f} m, fell {s['fell']}")
    assert sum(f["start_s"] > 1.0 for f in s["flights"]) >= 3 and not s["fell"]
