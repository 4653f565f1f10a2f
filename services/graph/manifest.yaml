# dora-hub style description of the graph service (the paper's PSGG).
id: graph
description: Probabilistic scene graph generator - association, fusion, Bayesian semantic belief, edges, TSDF.
path: python -m services.graph
inputs:
  sim/frame: Frame (depth, T_world_cam, intrinsics) - joined with observations by frame_id; newest frames kept
  perception/observations: Observations of one frame (support points, f_vis, f_text, vocabulary_id)
  sim/goal_result: GoalResult - frames named by a goal result are evicted from the frame cache last
queries_made:
  perception/vocabulary: Vocabulary (labels, text embeddings e_c, model_id) - fetched when an unknown vocabulary_id arrives
outputs:
  graph/update: SceneGraph after every integrated frame (frame_id = that frame, version increments)
queryables:
  graph/state: SceneGraph (full graph)
  graph/query: GraphQuery -> GraphQueryResult (belief in matching labels, cosine with node embeddings)
  diag/graph: ServiceStats (counters)
env:
  SCOUT_CONFIG: YAML/JSON file with GraphConfig fields
  SCOUT_STATE_DIR: folder for the persisted graph ("" = none)
  SCOUT_TEAM: other robots sharing this graph, comma-separated (their frames, observations and goal results are integrated; graph/update, graph/state, graph/query and the liveliness token also under their keys)
  SCOUT_PSGG__<FIELD>: association / belief / edge / merge parameters, e.g. SCOUT_PSGG__TAU=20
  SCOUT_TSDF__<FIELD>: TSDF parameters, e.g. SCOUT_TSDF__ENABLED=false
  SCOUT_BUS__<FIELD>: bus (mode, connect, listen, robot, namespace, ...)
  SCOUT_LOG_LEVEL: INFO
