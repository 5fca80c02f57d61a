"""References for the tracking cost: constant, step, or an integrated base velocity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReferenceSettings:
    """Scenario table: [reference].

    kind = "constant": x_ref(t) = target.
    kind = "step":     x_ref(t) = initial for t < step_time, target after.
    kind = "velocity": x_ref(t) = target with its position entries advanced by
                       velocity * t and its velocity entries set to velocity
                       (the paper's integrated desired coordinate velocity).
    """

    kind: str = "constant"
    target: tuple[float, ...] = ()
    initial: tuple[float, ...] | None = None   # step only
    step_time: float = 0.0                     # step only, s
    velocity: tuple[float, ...] | None = None  # velocity only: desired qd (nq entries)
