"""ciddp planner: contact-implicit DDP, pure maths (numpy + casadi).

Never imports mujoco or rerun: the planner knows no plant and no logger.
"""
