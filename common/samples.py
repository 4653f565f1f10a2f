"""One deterministic, valid instance of every message type: golden test data, fuzz seeds and bus probes.

``python -m common.samples --write-golden DIR`` rewrites the golden files; do that only on a deliberate wire
format change, together with a ``SCHEMA_VERSION`` bump.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from common import keys as K
from common import messages as m
from common.geometry import PinholeIntrinsics, camera_pose


def sample_messages(*, width: int = 64, height: int = 48) -> dict[str, m.Message]:
    """A valid message per key (queryable keys included), with small deterministic arrays."""
    rng = np.random.default_rng(7)
    intr = PinholeIntrinsics.from_fov(width=width, height=height, fov_y_rad=1.0)
    T = camera_pose(x_m=1.0, y_m=-0.5, yaw_rad=0.7, height_m=1.1, pitch_rad=0.3)
    labels = ["mug", "clock", "shelf"]
    emb = rng.normal(size=(3, 8)).astype(np.float32)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    goal = m.Goal(goal_id=4, x_m=1.5, y_m=0.25, yaw_rad=-1.2, kind="semantic", reason="uncertain node 2",
                  scores={"S_cert": 0.4, "S_cov": 0.1, "S_travel": 1.7, "S_final": 0.15}, stamp_s=12.5)
    node = m.GraphNode(node_id=2, label="mug", center=np.array([1.0, 2.0, 0.45]),
                       box_min=np.array([0.95, 1.95, 0.4]), box_max=np.array([1.05, 2.05, 0.5]),
                       belief=np.array([0.7, 0.2, 0.1]), entropy=0.80182, n_detections=3,
                       bearings_rad=np.array([0.1, 1.2, -2.0]), last_frame_id=9, n_points=120,
                       existence=0.93, concentration=np.array([2.5, 0.6, 0.3]), epistemic=0.21,
                       aleatoric=0.55)
    shelf = m.GraphNode(node_id=5, label="shelf", center=np.array([1.0, 2.0, 0.4]),
                        box_min=np.array([0.3, 1.8, 0.0]), box_max=np.array([1.7, 2.2, 0.8]),
                        belief=np.array([0.05, 0.05, 0.9]), entropy=0.394, n_detections=7,
                        bearings_rad=np.array([0.0]), last_frame_id=9, n_points=900, ambiguous=True)
    obs = m.Observation(bbox_xyxy=np.array([3, 4, 13, 10], dtype=np.int32), mask=rng.random((6, 10)) > 0.3,
                        points=rng.normal(size=(20, 3)).astype(np.float32), f_vis=emb[0].copy(),
                        f_text=emb[0].copy(), label="mug", confidence=0.83,
                        label_scores=np.array([0.8, 0.15, 0.05], dtype=np.float32), view_quality=0.8)
    return {
        K.FRAME: m.Frame(frame_id=9, goal_id=4, stamp_s=12.75, T_world_cam=T, intrinsics=intr,
                         rgb=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
                         depth=rng.uniform(0.0, 4.0, (height, width)).astype(np.float32),
                         segmentation=rng.integers(-1, 12, (height, width), dtype=np.int32)),
        K.GOAL: goal,
        K.GOAL_RESULT: m.GoalResult(goal_id=4, reached=True, reason="", frame_id=9,
                                    base_pose=m.BasePose(x_m=1.52, y_m=0.2, yaw_rad=-1.15), T_world_cam=T,
                                    path_length_m=2.4, stamp_s=12.8),
        K.ROBOT: m.RobotDescription(intrinsics=intr, camera_height_m=1.1, camera_pitch_rad=0.3,
                                    footprint_radius_m=0.25, max_range_m=4.0,
                                    start_pose=m.BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0)),
        K.OCCUPANCY: m.OccupancyMap(resolution_m=0.05, origin_x_m=-2.5, origin_y_m=-2.0,
                                    grid=np.where(rng.random((8, 10)) > 0.8, 100, 0).astype(np.int8)),
        K.GROUND_TRUTH: m.GroundTruth(
            scenario="sample",
            objects=[m.GroundTruthObject(object_id=0, label="shelf", kind="furniture",
                                         box_min=np.array([0.3, 1.8, 0.0]), box_max=np.array([1.7, 2.2, 0.8])),
                     m.GroundTruthObject(object_id=1, label="mug", box_min=np.array([0.95, 1.95, 0.4]),
                                         box_max=np.array([1.05, 2.05, 0.5]), yaw_rad=0.3)],
            relations=[m.Relation(subject=1, relation="on", object=0)]),
        K.VOCABULARY: m.Vocabulary(vocabulary_id="v-sample", model_id="test-encoder", labels=labels, embeddings=emb,
                                   logit_scale=12.5,
                                   label_log_prior=np.array([0.1, -0.2, 0.1], dtype=np.float32)),
        K.OBSERVATIONS: m.Observations(frame_id=9, stamp_s=12.9, backend="simulated", vocabulary_id="v-sample",
                                       T_world_cam=T, observations=[obs], processing_s=0.05),
        K.GRAPH_UPDATE: m.SceneGraph(version=3, frame_id=9, stamp_s=13.0, labels=labels, nodes=[node, shelf],
                                     edges=[m.GraphEdge(source=2, target=5, relation="on")], frames_integrated=3,
                                     belief_model="dirichlet", n_hidden=1),
        K.GRAPH_STATE: m.SceneGraph(version=3, frame_id=9, stamp_s=13.0, labels=labels, nodes=[node],
                                    edges=[], frames_integrated=3),
        K.GRAPH_QUERY: m.GraphQueryResult(text="where is the mug?", matches=[
            m.QueryMatch(node_id=2, label="mug", score=0.7, center=np.array([1.0, 2.0, 0.45]))]),
        K.MISSION_COMMAND: m.MissionCommand(command="start", mission_id="m1", method="scout", max_observations=50,
                                            seed=3),
        K.MISSION_COMMAND_REPLY: m.CommandReply(mission_id="m1", command="start", accepted=False,
                                                code="invalid_field", field="max_observations",
                                                reason="max_observations: 0 is outside the allowed range [1, 10000]",
                                                stamp_s=13.05),
        K.MISSION_STATUS: m.MissionStatus(mission_id="m1", method="scout", step=4, max_steps=50, coverage=0.42,
                                          mean_entropy=0.9, max_entropy=1.6, n_nodes=2, n_edges=1, converged=False,
                                          done=False, reason="", path_length_m=3.2, goal=goal,
                                          achieved_pose=m.BasePose(x_m=1.52, y_m=0.2, yaw_rad=-1.15),
                                          events=["goal 3 unreachable"], stamp_s=13.1, n_ambiguous=1,
                                          refused_goals=1, repeated_poses=0),
    }


def sample_requests() -> dict[str, m.Message]:
    """Valid request payloads of the queryables that take one."""
    return {K.GRAPH_QUERY: m.GraphQuery(text="where is the mug?", top_k=3)}


def sample_errors() -> dict[str, m.Message]:
    """Error replies: what a queryable answers a bad request with, per key."""
    return {K.GRAPH_QUERY: m.ErrorReply(key=K.GRAPH_QUERY, code="invalid_field", field="top_k",
                                        reason="top_k: 0 is outside the allowed range [1, 1000]", service="graph",
                                        stamp_s=13.2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--write-golden", type=Path, required=True, metavar="DIR")
    args = p.parse_args()
    args.write_golden.mkdir(parents=True, exist_ok=True)
    extra = {"diag": m.ServiceStats(service="graph", uptime_s=3.5, counters={"rx.sim/frame": 4}),
             "graph/query.request": sample_requests()[K.GRAPH_QUERY],
             "graph/query.error": sample_errors()[K.GRAPH_QUERY]}
    for key, msg in {**sample_messages(), **extra}.items():
        (args.write_golden / (key.replace("/", "__") + ".msgpack")).write_bytes(m.encode(msg))
        print("wrote", key)


if __name__ == "__main__":
    main()
