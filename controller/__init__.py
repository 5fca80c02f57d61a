"""ciddp controller: the closed loop composing planner, plant and logger."""
import os

# rerun's Rust core writes its own log lines to stderr (raw and coloured: a cut file's warning,
# a full disk's error). ciddp reports those events in one line of its own, so they stay off
# unless the user asks for them. It must be set before rerun is first imported.
os.environ.setdefault("RUST_LOG", "off")

# A robot file may be a RobotFromMJCF: the planner builds it from the MJCF's tree, which MuJoCo compiles.
from ciddp.controller.mjcf_tree import read_tree as _read_tree  # noqa: E402
from ciddp.planner.mjcf_robot import set_mjcf_reader as _set_mjcf_reader  # noqa: E402

_set_mjcf_reader(_read_tree)
