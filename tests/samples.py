"""Test data shared by more than one test file (not a test module itself)."""

# The smallest valid hopper scenario: only the required keys.
MINIMAL_HOPPER = """
robot = "hopper"
duration = 1.0
initial_state = [0.0, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]
[cost]
state = [10, 100, 5, 100, 1, 1, 0.1, 0.1]
control = [1e-2, 1e-4]
[reference]
target = [0.0, 0.6, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]
"""
