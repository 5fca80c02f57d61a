"""ciddp controller: the closed loop composing planner, plant and logger."""
import os

# rerun's Rust core writes its own log lines to stderr (raw and coloured: a cut file's warning,
# a full disk's error). ciddp reports those events in one line of its own, so they stay off
# unless the user asks for them. It must be set before rerun is first imported.
os.environ.setdefault("RUST_LOG", "off")
