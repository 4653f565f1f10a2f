# dora-hub style description of the ROS 2 bridge (it stands where the simulator stands, on a real robot)
id: bridge
description: ROS 2 robot over rmw_zenoh (CDR via rosbags) <-> SCOUT bus; camera + TF in, Nav2 goals out, scene graph to RViz
build: pip install -e '.[bridge]'
path: python -m services.bridge
inputs:
  planner/goal: Goal (newest wins) -> geometry_msgs/PoseStamped on <ns>/goal_pose
  graph/update: SceneGraph -> visualization_msgs/MarkerArray and std_msgs/String (node-link JSON)
  ros colour_topic: sensor_msgs/Image rgb8 | bgr8 | rgba8 | bgra8
  ros depth_topic: sensor_msgs/Image 16UC1 / mono16 (mm) | 32FC1 (m), registered to colour
  ros camera_info_topic: sensor_msgs/CameraInfo (rectified: zero distortion)
  ros tf_topic / tf_static_topic: tf2_msgs/TFMessage (world_frame <- camera frame chain, world_frame <- base_frame)
  ros pose_topic: geometry_msgs/PoseStamped of the camera optical frame (pose_source pose)
  ros map_topic: nav_msgs/OccupancyGrid (TRANSIENT_LOCAL, axis-aligned origin)
outputs:
  sim/frame: Frame (the first synchronised frame after arrival at a goal; every frame at most stream_hz)
  sim/goal_result: GoalResult (reached within goal tolerance, or timeout / superseded with reached=false)
  ros markers_topic: visualization_msgs/MarkerArray (scout_objects cubes, scout_labels "label belief", scout_relations lines)
  ros graph_json_topic: std_msgs/String
queryables:
  map/occupancy: OccupancyMap (the latest /map; unavailable until one arrived)
  sim/robot: RobotDescription (CameraInfo intrinsics, camera height/pitch from TF, footprint_radius_m, max_range_m)
  diag/bridge: ServiceStats (ros.rx.<role>, ros.rejected.<reason>, ros.dropped.<role>, frames, goals.*)
liveliness:
  scout/<robot>/alive/bridge, and rmw_zenoh tokens @ros2_lv/<domain>/<zid>/0/... NN / MP / MS
env:
  SCOUT_ROS__DOMAIN_ID: ROS_DOMAIN_ID (default 0)
  SCOUT_ROS__NAMESPACE: the robot's ROS namespace (default root)
  SCOUT_ROS__CONNECT: rmw_zenohd endpoint(s), e.g. tcp/localhost:7447 ("" = the SCOUT bus session)
  SCOUT_ROS__COLOUR_TOPIC / DEPTH_TOPIC / CAMERA_INFO_TOPIC / TF_TOPIC / TF_STATIC_TOPIC / POSE_TOPIC / MAP_TOPIC / GOAL_TOPIC / MARKERS_TOPIC / GRAPH_JSON_TOPIC
  SCOUT_ROS__WORLD_FRAME / BASE_FRAME / CAMERA_FRAME / POSE_SOURCE: map / base_link / "" (image frame) / tf
  SCOUT_SYNC_TOLERANCE_S: default 0.05; SCOUT_SYNC_MAX_WAIT_S: default 0.5
  SCOUT_GOAL_TOLERANCE_XY_M / SCOUT_GOAL_TOLERANCE_YAW_RAD: default 0.25 / 0.25; SCOUT_GOAL_TIMEOUT_S: default 120
  SCOUT_STREAM_HZ: default 0 (frames only on arrival)
  SCOUT_BUS__*: bus settings (common.bus.BusConfig)
