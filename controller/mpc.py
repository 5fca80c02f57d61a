"""Receding-horizon loop (the paper's section II-C) around any Plant."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MPCSettings:
    """Scenario table: [mpc]."""

    horizon: int = 50                 # N planner steps
    rate_hz: float = 200.0            # MPC updates per second
    max_iter_per_update: int = 2      # DDP iterations per update after start-up
    startup_max_iter: int = 200       # iterations of each start-up solve
    latency: str = "none"             # "none" | "fixed" | "measured"
    latency_s: float = 0.0            # the fixed compute delay, s (latency = "fixed")
