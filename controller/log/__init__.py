"""Rerun logging of runs, and reading the logs back: the only package that touches rerun.

One job per module:

    layout      the .rrd's entity paths and format marker, LogError: what writer and reader share
    writer      RunLogger, the MPC loop's sink writing a run to its .rrd (and a live viewer), from plain data
    live        LiveViewer: connect to a running viewer, spawn one, or serve one
    scene       Drawing: the 3D scene, the series' names, the blueprint and its camera
    columns     the hand-built arrow columns the writer and the scene send
    provenance  what a run was made with: software_versions, run_versions, GitDescribe
    reader      read_run -> RunLog: the Trace rebuilt bit for bit, a cut file read by rerun's framing

The log takes plain data (the scenario as its dict, the files it read): nothing here imports
controller.scenario. This face re-exports what the rest of the project uses.
"""

from ciddp.controller.log.layout import SOLVER_SERIES, LogError
from ciddp.controller.log.live import LiveViewer
from ciddp.controller.log.provenance import GitDescribe, run_versions, software_versions
from ciddp.controller.log.reader import RunLog, read_run
from ciddp.controller.log.scene import Drawing
from ciddp.controller.log.writer import FLUSH_EVERY_S, PLAN_EVERY_S, RunLogger, abandoned_streams

__all__ = ["FLUSH_EVERY_S", "PLAN_EVERY_S", "SOLVER_SERIES", "Drawing", "GitDescribe", "LiveViewer", "LogError",
           "RunLog", "RunLogger", "abandoned_streams", "read_run", "run_versions", "software_versions"]
