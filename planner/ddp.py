"""Control-limited iLQR (Gauss-Newton DDP) with a compiled hot path."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DDPSettings:
    """Solver settings. Scenario table: [ddp]."""

    max_iter: int = 100              # iterations per solve() unless the caller says otherwise
    tolerance: float = 1e-6          # stop when the relative cost reduction falls below this
    armijo_gamma: float = 0.01       # accept J' < J - gamma * expected reduction
    n_alphas: int = 8                # line-search step sizes, 1 .. min_alpha geometrically
    min_alpha: float = 1e-3
    reg_init: float = 1e-6           # Levenberg-Marquardt mu at the first solve
    reg_min: float = 1e-6            # Tassa's schedule: mu below this is set to 0
    reg_max: float = 1e10            # stop with "regularization_max" above this
    reg_factor: float = 1.6          # Tassa's dmu step
    boxqp_iterations: int = 8        # projected-Newton iterations of the box QP (unrolled)
