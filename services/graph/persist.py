"""Graph persistence: a versioned msgpack file so that a restarted graph service resumes with every integrated frame.

Format (``scout-graph`` version 2): a msgpack map ``{"header": {"format": "scout-graph", "version": 2},
"graph": {...}}``. The graph part holds the message counter, the frame bookkeeping, the vocabulary (labels, text
embeddings, label log-priors) and every node with its node-local state: support points, aggregated f_vis / f_text,
detection count, log-belief, existence log-odds and the per-frame evidence (frame id, camera x/y, weight, log q;
plus the folded sums of frames beyond the history bound). Version 1 (no per-frame evidence) is refused: its beliefs
cannot be split into frames again. Arrays are ``{"dtype", "shape", "data"}`` maps of raw little-endian C-order
bytes (the bus convention); no pickle, no extension types. Edges are not stored: they are recomputed from the nodes.
Writes are atomic (temp file in the same folder, fsync, ``os.replace``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from common.fileio import atomic_write_bytes
from services.graph.belief import FrameEvidence
from services.graph.core import ObjectNode, Psgg, Vocab
from services.graph.params import PsggParams

FORMAT = "scout-graph"
FORMAT_VERSION = 2
STATE_FILE = "graph_state.msgpack"
_DTYPES = {"float32", "float64", "int64"}


class StateFormatError(ValueError):
    """A state file this build cannot read; the message says what to do."""


def _arr(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.astype(a.dtype.newbyteorder("<")).tobytes()}


def _unarr(d: Any, where: str) -> np.ndarray:
    if not isinstance(d, dict) or d.get("dtype") not in _DTYPES or not isinstance(d.get("data"), bytes):
        raise StateFormatError(f"{where}: not an array record")
    dtype = np.dtype(d["dtype"]).newbyteorder("<")
    shape = tuple(int(s) for s in d["shape"])
    if int(np.prod(shape)) * dtype.itemsize != len(d["data"]):
        raise StateFormatError(f"{where}: {len(d['data'])} bytes do not fit shape {shape} of {d['dtype']}")
    return np.frombuffer(d["data"], dtype=dtype).reshape(shape).astype(np.dtype(d["dtype"]))


def dump_state(core: Psgg, *, version: int, stamp_s: float) -> bytes:
    """Serialise the generator's full state (plus the graph message counter ``version``) to bytes."""
    vocab = None
    if core.vocab is not None:
        v = core.vocab
        vocab = {"vocabulary_id": v.vocabulary_id, "model_id": v.model_id, "labels": list(v.labels),
                 "embeddings": _arr(v.embeddings), "logit_scale": float(v.logit_scale),
                 "log_prior": None if v.log_prior is None else _arr(np.asarray(v.log_prior, np.float64))}
    nodes = [{
        "node_id": n.node_id, "points": _arr(n.points.astype(np.float32)), "voxel_m": float(n.voxel_m),
        "f_vis": _arr(np.asarray(n.f_vis, np.float64)), "f_text": _arr(np.asarray(n.f_text, np.float64)),
        "n_detections": n.n_detections, "log_belief": _arr(np.asarray(n.log_belief, np.float64)),
        "first_frame_id": n.first_frame_id, "last_frame_id": n.last_frame_id,
        "existence_log_odds": float(n.existence_log_odds),
        "evidence": {
            "frame_id": _arr(np.array([e.frame_id for e in n.evidence], np.int64)),
            "camera_xy": _arr(np.array([[e.camera_x_m, e.camera_y_m] for e in n.evidence], np.float64).reshape(-1, 2)),
            "weight": _arr(np.array([e.weight for e in n.evidence], np.float64)),
            "log_q": _arr(np.array([e.log_q for e in n.evidence], np.float64).reshape(len(n.evidence), -1)),
        },
        "folded_log_q": None if n.folded_log_q is None else _arr(n.folded_log_q),
        "folded_weighted_q": None if n.folded_weighted_q is None else _arr(n.folded_weighted_q),
        "folded_weighted_log_q": None if n.folded_weighted_log_q is None else _arr(n.folded_weighted_log_q),
        "folded_weight": float(n.folded_weight),
    } for n in sorted(core.nodes.values(), key=lambda n: n.node_id)]
    doc = {
        "header": {"format": FORMAT, "version": FORMAT_VERSION},
        "graph": {
            "version": version, "frame_id": core.last_frame_id, "stamp_s": stamp_s,
            "frames_integrated": core.frames_integrated, "next_node_id": core.next_node_id,
            "integrated_frame_ids": sorted(core.integrated_frame_ids), "vocabulary": vocab, "nodes": nodes,
        },
    }
    return msgpack.packb(doc, use_bin_type=True)


def load_state(data: bytes, params: PsggParams, *, source: str = "graph state") -> tuple[Psgg, int, float]:
    """Rebuild (generator, message counter, stamp) from ``dump_state`` bytes; raises ``StateFormatError``."""
    try:
        doc = msgpack.unpackb(data, raw=False, strict_map_key=True, ext_hook=_refuse_ext)
    except (msgpack.exceptions.UnpackException, msgpack.exceptions.ExtraData, ValueError, TypeError) as exc:
        raise StateFormatError(f"{source} is not a valid msgpack file ({exc}); move it away to start an empty "
                               "graph") from exc
    header = doc.get("header") if isinstance(doc, dict) else None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise StateFormatError(f"{source} is not a {FORMAT} file; point state_dir at the graph service's own folder "
                               "or move the file away")
    if header.get("version") != FORMAT_VERSION:
        raise StateFormatError(
            f"{source} has {FORMAT} format version {header.get('version')!r}, this build reads version "
            f"{FORMAT_VERSION}: run the SCOUT release that wrote it, or move the file away to start an empty graph "
            "(a version-1 state has no per-frame evidence, which this build's beliefs and merges need)")
    try:
        g = doc["graph"]
        core = Psgg(params)
        if g["vocabulary"] is not None:
            v = g["vocabulary"]
            core.vocab = Vocab.create(vocabulary_id=v["vocabulary_id"], model_id=v["model_id"],
                                      labels=list(v["labels"]), embeddings=_unarr(v["embeddings"], "vocabulary"),
                                      logit_scale=float(v.get("logit_scale", 0.0)),
                                      log_prior=None if v.get("log_prior") is None else _unarr(v["log_prior"],
                                                                                             "vocabulary"))
        for rec in g["nodes"]:
            where = f"node {rec['node_id']}"
            node = ObjectNode(
                node_id=int(rec["node_id"]), points=_unarr(rec["points"], where).astype(np.float32),
                voxel_m=float(rec["voxel_m"]), f_vis=_unarr(rec["f_vis"], where), f_text=_unarr(rec["f_text"], where),
                n_detections=int(rec["n_detections"]), log_belief=_unarr(rec["log_belief"], where),
                evidence=_evidence(rec["evidence"], where),
                folded_log_q=None if rec["folded_log_q"] is None else _unarr(rec["folded_log_q"], where),
                folded_weighted_q=None if rec["folded_weighted_q"] is None else _unarr(rec["folded_weighted_q"],
                                                                                        where),
                # Absent from states written before the log pool: their folded frames (beyond max_views_per_node)
                # then count in the linear pool only.
                folded_weighted_log_q=None if rec.get("folded_weighted_log_q") is None else _unarr(
                    rec["folded_weighted_log_q"], where),
                folded_weight=float(rec.get("folded_weight", 0.0)),
                existence_log_odds=float(rec["existence_log_odds"]),
                first_frame_id=int(rec["first_frame_id"]), last_frame_id=int(rec["last_frame_id"]),
            )
            if len(node.points) == 0:
                raise StateFormatError(f"{source}: {where} has no support points")
            node.refit(params.overlap_voxel_m, point_voxel_m=params.point_voxel_m)
            core.nodes[node.node_id] = node
        core.next_node_id = int(g["next_node_id"])
        core.frames_integrated = int(g["frames_integrated"])
        core.last_frame_id = int(g["frame_id"])
        core.integrated_frame_ids = {int(f) for f in g["integrated_frame_ids"]}
        core.refresh_edges()
        return core, int(g["version"]), float(g["stamp_s"])
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, StateFormatError):
            raise
        raise StateFormatError(f"{source} is damaged ({type(exc).__name__}: {exc}); move it away to start an "
                               "empty graph") from exc


def _evidence(rec: Any, where: str) -> list[FrameEvidence]:
    frames = _unarr(rec["frame_id"], where)
    xy = _unarr(rec["camera_xy"], where)
    weight = _unarr(rec["weight"], where)
    log_q = _unarr(rec["log_q"], where)
    if not len(frames) == len(xy) == len(weight) == len(log_q):
        raise StateFormatError(f"{where}: evidence arrays differ in length")
    return [FrameEvidence(frame_id=int(f), camera_x_m=float(p[0]), camera_y_m=float(p[1]), weight=float(w),
                          log_q=np.array(q, np.float64)) for f, p, w, q in zip(frames, xy, weight, log_q, strict=True)]


def _refuse_ext(code: int, data: bytes) -> Any:
    raise StateFormatError(f"msgpack extension type {code} is not part of the {FORMAT} format")


def state_path(state_dir: str | Path) -> Path:
    """Where the state lives inside ``state_dir``."""
    return Path(state_dir) / STATE_FILE


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a reader sees the old file or the new one, never a torn one."""
    atomic_write_bytes(path, data)


def read_state(path: Path) -> bytes | None:
    """The state file's bytes, or None when there is none yet."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None
