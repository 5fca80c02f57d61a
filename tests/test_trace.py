"""ciddp.controller.trace: the arrays grow as a run goes; a run too long for memory is refused before it starts."""

import numpy as np
import pytest

from ciddp.controller import experiment
from ciddp.controller.experiment import ExperimentError, check_fits, run_experiment
from ciddp.controller.scenario import load_scenario
from ciddp.controller.trace import MPC_FIELDS, PLANT_FIELDS, Trace


def append_rows(trace: Trace, n_plant: int, every: int = 5) -> None:
    nx, nu, N, K = trace.nx, trace.nu, trace.horizon, trace.n_contacts
    for i in range(n_plant):
        if i % every == 0:
            j = i // every
            trace.append_mpc(j * 0.005, float(j), j, 1.0, 0.0, 0.1, j % 2 == 0, 0.0,
                             np.full((N + 1, nx), j), np.full((N, nu), -j), np.full((N, K, 2), 0.5 * j))
        trace.append_plant(i * 0.001, np.full(nx, i), np.full(nu, -i), np.full((K, 2), i), np.full(K, 2.0 * i),
                           np.full(nx, 0.5 * i))


def test_storage_doubles_and_keeps_every_row():
    trace = Trace(8, 2, 4, 0.001, 0.005, n_contacts=1, capacity_plant=1, capacity_mpc=1)
    append_rows(trace, 1000)
    assert (trace.n_plant, trace.n_mpc) == (1000, 200)
    assert len(trace._plant["t"]) == 1024 and len(trace._mpc["mpc_t"]) == 256   # doubled from 1
    assert np.array_equal(trace.x[:, 3], np.arange(1000)) and np.array_equal(trace.u[:, 1], -np.arange(1000))
    assert np.array_equal(trace.X_plan[:, 4, 7], np.arange(200)) and trace.failed.sum() == 100
    for field in PLANT_FIELDS:
        assert len(getattr(trace, field)) == 1000, field     # views of the filled rows only
    for field in MPC_FIELDS:
        assert len(getattr(trace, field)) == 200, field


def test_bytes_for_is_what_the_arrays_take():
    trace = Trace(8, 2, 50, 0.001, 0.005, n_contacts=1, capacity_plant=1, capacity_mpc=1)
    append_rows(trace, 40)
    taken = sum(getattr(trace, f).nbytes for f in PLANT_FIELDS + MPC_FIELDS)
    assert trace.bytes_for(40, 8) == taken
    # A hopper row: 22 float64 per plant step; per MPC update 8 scalars, N = 50 plans and the
    # predicted state with its time.
    assert trace.bytes_for(1, 0) == 22 * 8
    assert trace.bytes_for(0, 1) == 6 * 8 + 8 + 1 + 8 * (51 * 8 + 50 * 2 + 50 * 2) + 8 * (8 + 1)


def test_the_prediction_error_is_the_state_reached_minus_the_state_predicted():
    """Row j of prediction_error: x at the plant step of t_predicted[j] minus x_predicted[j]; NaN without a
    prediction and where the run ended before its time. A trace without the fields (an older log) has none."""
    trace = Trace(8, 2, 4, 0.001, 0.005, n_contacts=1)
    for i in range(10):   # x[i] = i in every entry
        if i % 5 == 0:
            predicted = np.full(8, 0.25) if i == 0 else np.nan
            trace.append_mpc(i * 0.001, 0.0, 1, 1.0, 0.0, 0.1, False, 0.0, np.zeros((5, 8)), np.zeros((4, 2)),
                             np.zeros((4, 1, 2)), predicted, 0.003 if i == 0 else np.nan)
        trace.append_plant(i * 0.001, np.full(8, float(i)), np.zeros(2), np.zeros((1, 2)), np.zeros(1), np.zeros(8))
    trace.append_mpc(0.01, 0.0, 1, 1.0, 0.0, 0.1, False, 0.0, np.zeros((5, 8)), np.zeros((4, 2)),
                     np.zeros((4, 1, 2)), np.zeros(8), 0.012)          # due after the last plant row
    error = trace.prediction_error()
    assert error.shape == (3, 8)
    assert np.array_equal(error[0], np.full(8, 2.75)) and np.all(np.isnan(error[1:]))
    arrays = {f: getattr(trace, f) for f in PLANT_FIELDS + MPC_FIELDS if f not in ("x_predicted", "t_predicted")}
    older = Trace.from_arrays(0.001, 0.005, **arrays)
    assert np.all(np.isnan(older.x_predicted)) and older.x_predicted.shape == (3, 8)


def test_a_run_too_long_for_memory_is_refused_in_one_line():
    scenario = load_scenario("hop_in_place", duration=1e5)
    with pytest.raises(ExperimentError) as info:
        check_fits(scenario)
    message = str(info.value)
    assert "\n" not in message and "duration: 100000 s" in message and "GB of memory" in message
    gb = float(message.split("would need ")[1].split(" GB")[0])
    assert gb == pytest.approx(116.0, rel=0.01)   # 1e8 plant rows of 176 B, 2e7 MPC rows of 4.9 kB
    check_fits(load_scenario("hop_in_place", duration=60.0))
    with pytest.raises(ExperimentError):                    # 60 s of hopper is 70 MB: not in 100 MB
        check_fits(load_scenario("hop_in_place", duration=60.0), available=100_000_000)


def test_the_loop_grows_the_trace_instead_of_preallocating_the_run(monkeypatch):
    monkeypatch.setattr(experiment, "INITIAL_PLANT_ROWS", 8)
    scenario = load_scenario("hop_in_place", plant="model", duration=0.05)
    trace = run_experiment(scenario)
    assert (trace.n_plant, trace.n_mpc) == (50, 10)
    assert len(trace._plant["t"]) == 64                     # 8 -> 16 -> 32 -> 64: grown as it went
    assert np.array_equal(trace.t, np.arange(50) * 0.001) and np.all(np.isfinite(trace.x))
