# dora-hub style description of the simulator service.
id: sim
description: pybullet world of a scene file; RGB-D camera on a teleported base with a pose-tolerance model
build: pip install -e '.[sim]'
path: python -m services.sim
inputs:
  planner/goal: Goal (newest wins; superseded goals are counted as dropped.planner/goal)
outputs:
  sim/frame: Frame (published before the result; segmentation only with publish_segmentation)
  sim/goal_result: GoalResult (reached, reason, frame_id, achieved base_pose, T_world_cam, path_length_m)
queryables:
  map/occupancy: OccupancyMap (computed from the world at 5 cm, or map_file)
  sim/ground_truth: GroundTruth (objects, boxes, on/inside/belong/next_to relations)
  sim/robot: RobotDescription (intrinsics, camera height/pitch, footprint, start pose)
  diag/sim: ServiceStats
env:
  SCOUT_SCENARIO: scene name under scenarios/ or a path (default challenging)
  SCOUT_RENDERER: auto | egl | tiny (default auto)
  SCOUT_WIDTH / SCOUT_HEIGHT: image size override
  SCOUT_FRAME_ID_OFFSET / SCOUT_FRAME_ID_STRIDE: robot k of a team of n sharing one graph uses k / n (ids k, k + n, ...)
  SCOUT_START_X_M / SCOUT_START_Y_M / SCOUT_START_YAW_RAD: a start pose instead of the scene's (all three)
  SCOUT_PUBLISH_SEGMENTATION: 0/1 (default 0)
  SCOUT_TOLERANCE_XY_M: default 0.10
  SCOUT_TOLERANCE_YAW_RAD: default 0.1047 (6 degrees)
  SCOUT_SEED: default 0
  SCOUT_MAP_FILE: ROS map_server YAML to serve instead of the computed map
  SCOUT_MAP_RESOLUTION_M: default 0.05
  SCOUT_STATE_DIR: folder for sim_state.json (pose and next frame id), so a restarted sim resumes; "" = off
  SCOUT_BUS__*: bus settings (common.bus.BusConfig)
