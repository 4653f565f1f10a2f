# dora-hub style description of the perception service
id: perception
description: Per-frame open-vocabulary object observations (mask, world support points, f_vis, f_text, label scores)
run: python -m services.perception [--config PATH]
inputs:
  sim/frame: Frame (newest wins; dropped frames counted as dropped.sim/frame)
  sim/goal_result: GoalResult - a frame that answers a goal is processed first even after a flood overwrote it
outputs:
  perception/observations: Observations (one per processed frame, possibly empty; backend field names the backend)
queryables:
  perception/vocabulary: Vocabulary (labels, their L2-normalised embeddings e_c in the space of f_vis, and logit_scale = the tau of label_scores)
queries:
  sim/ground_truth: GroundTruth (simulated backend only, labels of segmentation ids)
env:
  SCOUT_BACKEND: embedded | simulated | openvocab (default embedded)
  SCOUT_VOCABULARY: comma-separated labels
  SCOUT_FUSION_WEIGHT_CROP: f_vis fusion weight of the box crop (1 - w for the masked crop)
  SCOUT_TAU: temperature tau of label_scores and Vocabulary.logit_scale (unset = calibrated backend default; openvocab = CLIP logit scale)
  SCOUT_PROPOSE_STRUCTURES: class-agnostic furniture proposals (embedded, default true)
  SCOUT_DROP_WALL_FRAGMENTS: drop fragments of large vertical room-boundary planes (embedded, default true)
  SCOUT_VISUAL_CALIBRATION: none | mean | prior (embedded ConSE image-side calibration, default none)
  SCOUT_PROMPT_TEMPLATES: average label/class texts over prompt templates (embedded, default false)
  SCOUT_DBSCAN_EPS_M: DBSCAN radius (m)
  SCOUT_DBSCAN_MIN_POINTS: DBSCAN core size
  SCOUT_USE_SSD: merge SSD-MobileNet COCO boxes (embedded)
  SCOUT_SEED: sensor-model seed (simulated)
  SCOUT_DETECTOR_MODEL: Grounding DINO id or folder (openvocab)
  SCOUT_SEGMENTER_MODEL: SAM id or folder (openvocab)
  SCOUT_EMBEDDER_MODEL: CLIP id or folder (openvocab)
  SCOUT_DEVICE: auto | cpu | cuda (openvocab)
  SCOUT_BUS__CONNECT: bus endpoints
  SCOUT_LOG_LEVEL: INFO
