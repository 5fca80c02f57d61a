"""ciddp controller: the closed loop composing planner, plant and logger."""
