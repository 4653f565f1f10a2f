# Graph parameters for the simulated sensor, fitted on TRAINING scenes (scout run/eval apply this file to the graph
# when perception is `simulated` and no --config or SCOUT_CONFIG is given).
# bench/fit_graph.py on 19 recorded simulated-correlated train missions (train-00..09, SCOUT and lawnmower;
# docs/data/fit_graph_train_simulated.txt): with the Dirichlet belief the fragment merge route helps here
# (node/edge F1 0.472/0.716 with it, 0.442/0.656 without), the opposite of `embedded` (0.245/0.293 with it,
# 0.302/0.428 without), whose defaults are PsggParams'. The simulated sensor's masks fragment differently.
# Refitted on 20 missions of the sensor refitted to the learned projection's perception (4b9a376;
# docs/data/fit_graph_train_simulated_refit.txt): route on 0.693/0.738, off 0.641/0.657; kept.
psgg:
  merge_fragment_with_existence: true
