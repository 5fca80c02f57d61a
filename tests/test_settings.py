"""ciddp.planner.settings: every setting says whether it changes the compiled code, and the key of a
build is derived from those marks (compile_key, controller.scenario.build_identity)."""

from __future__ import annotations

import dataclasses
import hashlib

import pytest

from ciddp.controller.mpc import MPCSettings
from ciddp.controller.reference import ReferenceSettings, Waypoint
from ciddp.controller.scenario import RUNS_DIR, Scenario, build_identity, distinct_builds, load_scenario
from ciddp.planner import compiled, cost, robots
from ciddp.planner.cost import CostWeights
from ciddp.planner.ddp import DDPSettings, build_functions
from ciddp.planner.model import ModelSettings, robot_fingerprint
from ciddp.planner.settings import compile_key, compile_mark, compile_time, run_time, same_compiled_code

# Every settings dataclass a scenario holds, but PlantSettings and Push (controller/plant.py):
# the planner never reads them, and Scenario marks its `plant` table run-time as a whole.
MARKED = (ModelSettings, DDPSettings, CostWeights, MPCSettings, ReferenceSettings, Waypoint, Scenario)
SHIPPED = sorted(p.stem for p in RUNS_DIR.glob("*.toml"))


@pytest.mark.parametrize("cls", MARKED, ids=lambda c: c.__name__)
def test_every_field_is_marked_compile_time_or_run_time(cls):
    for f in dataclasses.fields(cls):
        nested = isinstance(f.type, type) and dataclasses.is_dataclass(f.type) or f.type in (
            "ModelSettings", "DDPSettings", "CostWeights", "MPCSettings", "ReferenceSettings")
        assert compile_mark(f) is not None or nested, f"{cls.__name__}.{f.name} is not marked"


def test_the_compile_time_fields_are_these():
    """The table of docs/design.md ("Settings: compile-time and run-time")."""
    def marked(cls, mark):
        return [f.name for f in dataclasses.fields(cls) if compile_mark(f) is mark]

    assert marked(ModelSettings, True) == ["dt", "integrator", "jacobian"]
    assert marked(DDPSettings, True) == ["n_alphas", "first_batch", "later_batch", "boxqp_enumeration_max",
                                         "boxqp_iterations", "value_gradient", "shooting"]
    assert marked(MPCSettings, True) == ["horizon"]
    assert marked(CostWeights, True) == ["height_pairs", "clearance_contacts", "support_groups", "placement_contacts", "slip_contacts"] and marked(ReferenceSettings, True) == []
    assert [f.name for f in dataclasses.fields(CostWeights) if callable(compile_mark(f))] == [
        "state_lower", "state_upper", "pitch_rate_weight"]


def test_compile_key_holds_the_compile_time_fields_only():
    base = ModelSettings()
    assert compile_key(base) == (("dt", 0.005), ("integrator", "semi_implicit"), ("jacobian", "direct"))
    assert same_compiled_code(base, dataclasses.replace(base, rho=0.0, rho_sep=0.0))
    assert not same_compiled_code(base, dataclasses.replace(base, dt=0.01))
    assert not same_compiled_code(base, dataclasses.replace(base, jacobian="inverse_dynamics"))
    ddp = DDPSettings()
    assert same_compiled_code(ddp, dataclasses.replace(ddp, max_iter=3, tolerance=1e-3, reg_max=1.0, min_alpha=0.1))
    assert not same_compiled_code(ddp, dataclasses.replace(ddp, shooting="multiple"))
    # the soft bounds' values are inputs; which states have one is compiled
    w = CostWeights(state=(1.0, 1.0), control=(1.0,), state_lower=(-1.0, -cost.NO_BOUND))
    assert same_compiled_code(w, dataclasses.replace(w, state_lower=(-2.0, -cost.NO_BOUND), state=(5.0, 5.0)))
    assert not same_compiled_code(w, dataclasses.replace(w, state_lower=(-1.0, -1.0)))


def test_an_unmarked_field_is_an_error_not_a_silent_run_time_one():
    @dataclasses.dataclass(frozen=True)
    class Forgotten:
        a: float = compile_time(1.0)
        b: float = run_time(2.0)
        c: float = 3.0

    with pytest.raises(TypeError, match=r"Forgotten\.c: not marked"):
        compile_key(Forgotten())


def _generated_c(scenario) -> str:
    """The C source of the scenario's DDP library, as DDP(...) generates it (nothing compiled)."""
    robot = scenario.robot_spec
    model = robot.model(scenario.model)
    N = scenario.mpc.horizon
    from ciddp.controller.experiment import height_shaping, pitch_rate_state
    functions = build_functions(model, N, scenario.ddp, cost.bounded_states(scenario.cost, robot.nx),
                                pitch_rate_state(scenario), height_shaping(scenario))
    return hashlib.sha256(compiled.generate_source(functions, f"ciddp_{model.name}_N{N}").encode()).hexdigest()


def test_build_identity_tells_the_distinct_builds_as_their_generated_c_does():
    """Over the shipped scenarios and variations of one: equal identities, equal C; and unequal
    identities, unequal C (no build is missed, none made twice). The go2 scenarios' C takes about
    10 s each to generate: their identities are the next test's."""
    scenarios = [load_scenario(name) for name in SHIPPED if not name.startswith("go2_")]
    hop = load_scenario("hop_in_place")
    scenarios += [
        dataclasses.replace(hop, model=dataclasses.replace(hop.model, rho=0.0, rho_sep=0.0)),  # run-time
        dataclasses.replace(hop, ddp=dataclasses.replace(hop.ddp, max_iter=5, armijo_gamma=0.2), seed=3,
                            plant=dataclasses.replace(hop.plant, mass_scale=1.3, friction=0.5)),
        dataclasses.replace(hop, model=dataclasses.replace(hop.model, dt=0.01)),             # compile-time
        dataclasses.replace(hop, mpc=dataclasses.replace(hop.mpc, horizon=20)),
        dataclasses.replace(hop, ddp=dataclasses.replace(hop.ddp, later_batch=2)),
    ]
    identities = [build_identity(s) for s in scenarios]
    sources = [_generated_c(s) for s in scenarios]
    for i in range(len(scenarios)):
        for j in range(i):
            assert (identities[i] == identities[j]) == (sources[i] == sources[j]), (i, j)
    assert len(set(identities)) < len(identities)  # some builds are shared


def test_the_go2_scenarios_share_builds_where_only_weights_differ():
    """The height terms are compiled by the contacts they name, their weights are run-time: the
    perturbed trot and the twin (other plants) plan with the trot's build, the turn with the bound's,
    the rear with the stand's; the pronk and the multiple-shooting trot each need their own."""
    identity = {name: build_identity(load_scenario(name)) for name in SHIPPED if name.startswith("go2_")}
    assert identity["go2_trot_perturbed"] == identity["go2_trot"] == identity["go2_trot_twin"]
    assert identity["go2_turn"] == identity["go2_bound"]
    assert identity["go2_rear"] == identity["go2_stand"]
    assert len({identity[n] for n in ("go2_stand", "go2_trot", "go2_pronk", "go2_bound")}) == 4
    trot = load_scenario("go2_trot")
    assert build_identity(load_scenario("go2_trot", overrides=["cost.support_weight=0.0"])) == identity["go2_trot"]
    assert build_identity(load_scenario("go2_trot", overrides=['ddp.shooting="multiple"'])) != identity["go2_trot"]
    assert trot.cost.shaped and not load_scenario("go2_stand").cost.shaped


def test_a_robot_fingerprint_is_its_content():
    hopper = robots.load("hopper")
    assert robot_fingerprint(hopper) == robot_fingerprint(robots.load("hopper"))
    assert robot_fingerprint(hopper.with_friction(0.5)) != robot_fingerprint(hopper)
    assert robot_fingerprint(hopper.with_mass_scale(1.0)) == robot_fingerprint(hopper)
    assert robot_fingerprint(hopper.with_mass_scale(1.0 + 1e-15)) != robot_fingerprint(hopper)  # exact


def test_a_sweeps_distinct_builds_are_known_from_its_runs_scenarios(tmp_path):
    """What the sweep's cache warming needs: an axis that changes the compiled code (the horizon)
    and one that does not (the plant's friction), 2 x 2 runs x 2 seeds: two builds."""
    from ciddp.controller import sweep as sw

    path = tmp_path / "h.toml"
    path.write_text('scenario = "hop_in_place"\nseeds = 2\n[set]\nduration = 0.1\n'
                    '[[axis]]\nkey = "mpc.horizon"\nvalues = [4, 5]\n'
                    '[[axis]]\nkey = "plant.friction"\nvalues = [0.5, 1.0]\n'
                    '[[axis]]\nkey = "model.rho"\nvalues = [0.0, 0.1]\n')
    runs = sw.Plan(sw.read_sweep(path)).runs()
    builds = distinct_builds([run.scenario for run in runs])
    assert len(runs) == 16 and [s.mpc.horizon for s in builds] == [4, 5]
    assert builds[0] is runs[0].scenario
