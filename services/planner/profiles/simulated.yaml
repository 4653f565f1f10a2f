# Planner parameters for the simulated sensor (scout run/eval apply this file to the planner when perception is
# `simulated` and no --config or SCOUT_CONFIG is given): the paper's coverage range, the camera's whole range
# (0). The default 2.5 m is the range the `embedded` perception finds objects at (services/planner/config.py); the
# simulated sensor's detections do not fade with distance that way, and its results reproduce the paper's setting.
coverage_range_m: 0
