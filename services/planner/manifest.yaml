# dora-hub style description of the planner service
id: planner
description: >
  SCOUT's Uncertainty-guided Traversal (UGT) planner, the lawnmower baseline and the mission loop:
  chooses the next viewpoint from the scene graph and the prior map, and drives the mission to convergence.
build: pip install -e .[planner]
path: python -m services.planner
inputs:
  mission/command: MissionCommand (start | stop, method scout | lawnmower, max_observations)
  sim/goal_result: GoalResult (matched by goal_id; achieved base_pose, frame_id)
  graph/update: SceneGraph (matched by frame_id of the goal result)
outputs:
  planner/goal: Goal (goal_id, pose, kind semantic | geometric | lawnmower, reason, scores S_cert/S_cov/S_travel/S_final)
  mission/status: MissionStatus (every step, and a final one with done=true)
queries:
  map/occupancy: OccupancyMap (at mission start, after a sim restart)
  sim/robot: RobotDescription (at mission start, after a sim restart)
  graph/state: SceneGraph (at mission start, after a graph restart, when a graph update times out)
queryables:
  diag/planner: ServiceStats
liveliness: scout/<robot>/alive/planner
env:
  SCOUT_CONFIG: path of a YAML/JSON PlannerConfig file
  SCOUT_BUS__CONNECT: zenoh endpoints, comma-separated
  SCOUT_BUS__NAMESPACE: zenoh namespace
  SCOUT_AUTOSTART: start a mission at start-up (true/false)
  SCOUT_METHOD: scout | lawnmower (autostart)
  SCOUT_MAX_OBSERVATIONS: observation cap (autostart; default 50)
  SCOUT_W_CERT / SCOUT_W_COV: score weights (must sum to 1)
  SCOUT_ADAPTIVE: beyond-the-paper stall handling (true/false)
  SCOUT_TEAM: teammates sharing the graph, comma-separated: their planner/goal, sim/goal_result and mission/status are read on their keys (docs/planner.md)
  SCOUT_GOAL_TIMEOUT_S / SCOUT_GRAPH_TIMEOUT_S: waits before the logged fallbacks
  SCOUT_STATE_DIR: folder where the running mission is persisted (mission_state.json); a restarted planner resumes it
