"""Another solver on exactly the same model: IPOPT (casadi.nlpsol) against DDP.

The Model's CasADi step function and the cost's symbolic stage terms define a
multiple-shooting NLP; its optimum must be the optimum DDP converges to. This
checks the DDP (backward pass, box QP, line search) end to end against an
independent, general-purpose solver.
"""

import dataclasses

import numpy as np
import pytest

from ciddp.planner import cost
from ciddp.planner.model import ModelSettings
from ciddp.planner.robots import load
from ciddp.planner.ddp import DDP, DDPSettings
from ciddp.planner.nlp import MultipleShooting

CARTPOLE = load("cartpole")

N = 40
WEIGHTS = cost.CostWeights(state=(1.0, 10.0, 0.1, 0.1), control=(1e-2,), terminal=(10.0, 100.0, 1.0, 1.0))


def ipopt_solution(model, x0, X_ref, weights, U_guess):
    result = MultipleShooting(model, N, tolerance=1e-12).solve(x0, X_ref, weights, U_guess)
    assert result.success, result.status
    # the returned trajectory satisfies the shooting constraints: it is the rollout of its controls
    np.testing.assert_allclose(result.X, model.rollout(x0, result.U), atol=1e-8)
    return result.cost, result.U


@pytest.mark.parametrize("value_gradient", ["model", "first_order"])
@pytest.mark.parametrize("limit", [30.0, 2.0])  # 2 N: the box constraints are active
def test_ddp_reaches_the_ipopt_optimum_on_the_same_model(limit, value_gradient):
    robot = dataclasses.replace(CARTPOLE, actuators=(dataclasses.replace(CARTPOLE.actuators[0], limit=limit),))
    model = robot.model(ModelSettings(dt=0.02))
    ddp = DDP(model, N, DDPSettings(max_iter=500, tolerance=1e-12, value_gradient=value_gradient))
    x0 = np.array([0.0, 0.6, 0.0, 0.0])
    X_ref = np.zeros((N + 1, 4))
    U0 = np.zeros((N, 1))
    result = ddp.solve(x0, U0, X_ref, WEIGHTS)
    J_ipopt, U_ipopt = ipopt_solution(model, x0, X_ref, WEIGHTS, U0)
    assert result.cost == pytest.approx(J_ipopt, rel=1e-7)
    assert np.allclose(result.U, U_ipopt, atol=1e-4)
    if limit == 2.0:
        assert np.isclose(np.abs(result.U).max(), 2.0), "the limit must be active for this case to test it"


def test_the_swingup_baseline_ddp_stops_at_an_optimum_of_the_nlp():
    """The bench's swing-up (ciddp bench, baselines.ipopt_swingup): DDP's answer is
    a local optimum of the NLP, IPOPT started there stays there (the problem has
    several, so DDP and IPOPT from the same start may end at different ones)."""
    from ciddp.controller.baselines import swingup_problem
    from ciddp.planner.bench import SWINGUP_TOLERANCE, SWINGUP_VALUE_GRADIENT

    problem = swingup_problem()
    model, N, (weights, x0, U0, X_ref) = problem.model, problem.N, problem.inputs()
    ddp = problem.solver(max_iter=1000, tolerance=SWINGUP_TOLERANCE, value_gradient=SWINGUP_VALUE_GRADIENT)
    result = ddp.solve(x0, U0, X_ref, weights)
    print(f"swing-up: {result.stop_reason} after {result.iterations} iterations, cost {result.cost:.6f}")
    assert result.stop_reason == "converged" and result.iterations < 100
    assert abs(result.X[-1, 1] - np.pi) < 0.05, "it swings up"
    polished = MultipleShooting(model, N).solve(x0, X_ref, weights, result.U)
    assert polished.success and polished.cost == pytest.approx(result.cost, rel=1e-7)
    assert np.abs(polished.U - result.U).max() < 1e-3 * model.u_max[0]
