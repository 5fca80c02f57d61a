"""The sweep's user error: what a sweep file, a sweep directory or a sweep command line gets wrong."""

from __future__ import annotations

from ciddp.controller.scenario import ScenarioError


class SweepError(ScenarioError):
    """A sweep the user wrote or asked for is wrong: one line naming the file and the key."""


def one_line(message: object) -> str:
    """A message (an exception's, maybe multi-line) as one line."""
    return " ".join(str(message).split()) or "(no message)"
