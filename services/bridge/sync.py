"""Time synchronisation of colour, depth, camera info and pose into posed RGB-D frames (pure, no Zenoh).

``FrameSync`` keeps the last few colour and depth images, the latest camera info and the camera pose source (a
``TfBuffer`` or PoseStamped samples). The clock is the newest stamp it has been given on any input (message time,
not the host's: a bag replays at any speed and a robot's clock need not match this machine's). A colour image is
assembled with the depth image nearest in time (within ``tolerance_s``), the latest camera info and the camera pose at
its stamp; while one of them is missing it waits, until the clock passes its stamp by ``max_wait_s``: then it is
rejected with the reason of its last attempt. Depth images that no colour image took are counted as unmatched.
"""

from __future__ import annotations

import bisect
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from common.geometry import PinholeIntrinsics
from services.bridge.convert import RosInputError
from services.bridge.tf import TfBuffer


@dataclass(frozen=True)
class SyncParams:
    """How frames are assembled. ``camera_frame`` "" = the colour image's header frame."""

    tolerance_s: float = 0.05
    max_wait_s: float = 0.5
    world_frame: str = "map"
    camera_frame: str = ""
    pose_source: str = "tf"  # tf | pose (a PoseStamped of the camera's optical frame in the world frame)
    use_segmentation: bool = False
    queue_len: int = 16


@dataclass(frozen=True)
class Assembled:
    """One posed RGB-D frame, ready to become a ``Frame``."""

    stamp_s: float
    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: PinholeIntrinsics
    T_world_cam: np.ndarray
    segmentation: np.ndarray | None = None


@dataclass
class _Colour:
    stamp_s: float
    rgb: np.ndarray
    frame_id: str
    last_reason: RosInputError | None = None


@dataclass
class FrameSync:
    """Nearest-stamp synchroniser; ``rejected`` counts the reasons of every image it gave up on."""

    params: SyncParams = field(default_factory=SyncParams)
    tf: TfBuffer = field(default_factory=TfBuffer)
    rejected: Counter[str] = field(default_factory=Counter)
    clock_s: float = float("-inf")
    camera_info: PinholeIntrinsics | None = None

    def __post_init__(self) -> None:
        n = self.params.queue_len
        self._colour: deque[_Colour] = deque()
        self._depth: deque[tuple[float, np.ndarray]] = deque(maxlen=n)
        self._seg: deque[tuple[float, np.ndarray]] = deque(maxlen=n)
        self._pose_stamps: list[float] = []
        self._poses: list[np.ndarray] = []

    # -- inputs ------------------------------------------------------------------------------------------------------
    def tick(self, stamp: float) -> None:
        """Advance the clock to ``stamp`` (every input does)."""
        self.clock_s = max(self.clock_s, stamp)

    def add_colour(self, stamp: float, rgb: np.ndarray, frame_id: str) -> list[RosInputError]:
        """Queue a colour image; returns the rejections of older images it pushed out of a full queue."""
        self.tick(stamp)
        self._colour.append(_Colour(stamp, rgb, frame_id))
        out = []
        while len(self._colour) > self.params.queue_len:
            old = self._colour.popleft()
            out.append(self._give_up(old))
        return out

    def add_depth(self, stamp: float, depth_m: np.ndarray) -> None:
        self.tick(stamp)
        if len(self._depth) == self._depth.maxlen:
            self.rejected["unmatched_depth"] += 1
        self._depth.append((stamp, depth_m))

    def add_segmentation(self, stamp: float, seg: np.ndarray) -> None:
        self.tick(stamp)
        self._seg.append((stamp, seg))

    def set_camera_info(self, stamp: float, intrinsics: PinholeIntrinsics) -> None:
        self.tick(stamp)
        self.camera_info = intrinsics

    def add_pose(self, stamp: float, T_world_cam: np.ndarray) -> None:
        """A camera pose sample (``pose_source: pose``)."""
        self.tick(stamp)
        i = bisect.bisect_right(self._pose_stamps, stamp)
        self._pose_stamps.insert(i, stamp)
        self._poses.insert(i, T_world_cam)
        if len(self._poses) > 4 * self.params.queue_len:
            del self._pose_stamps[0], self._poses[0]

    # -- matching ----------------------------------------------------------------------------------------------------
    def _nearest(self, items: deque[tuple[float, np.ndarray]], stamp: float, what: str) -> int:
        if not items:
            raise RosInputError("unmatched", f"no {what} image yet")
        best = min(range(len(items)), key=lambda i: abs(items[i][0] - stamp))
        dt = items[best][0] - stamp
        if abs(dt) > self.params.tolerance_s:
            raise RosInputError("unmatched", f"nearest {what} image is {dt:+.3f} s from the colour image "
                                        f"(tolerance {self.params.tolerance_s} s)")
        return best

    def _pose(self, c: _Colour) -> np.ndarray:
        p = self.params
        if p.pose_source == "tf":
            return self.tf.lookup(p.world_frame, p.camera_frame or c.frame_id, c.stamp_s, tolerance_s=p.tolerance_s)
        if not self._poses:
            raise RosInputError("stale_tf", "no camera pose yet")
        i = min(range(len(self._poses)), key=lambda j: abs(self._pose_stamps[j] - c.stamp_s))
        dt = self._pose_stamps[i] - c.stamp_s
        if abs(dt) > p.tolerance_s:
            raise RosInputError("stale_tf", f"nearest camera pose is {dt:+.3f} s from the image (tolerance "
                                       f"{p.tolerance_s} s)")
        return self._poses[i]

    def _assemble(self, c: _Colour) -> Assembled:
        if self.camera_info is None:
            raise RosInputError("missing_camera_info", "no sensor_msgs/CameraInfo received yet")
        intr = self.camera_info
        if c.rgb.shape[:2] != (intr.height, intr.width):
            raise RosInputError("size_mismatch", f"colour image {c.rgb.shape[1]}x{c.rgb.shape[0]} does not match the "
                                            f"camera info {intr.width}x{intr.height}")
        d = self._nearest(self._depth, c.stamp_s, "depth")
        depth = self._depth[d][1]
        if depth.shape != c.rgb.shape[:2]:
            raise RosInputError("size_mismatch", f"depth image {depth.shape[1]}x{depth.shape[0]} does not match the "
                                            f"colour image {c.rgb.shape[1]}x{c.rgb.shape[0]} (publish depth "
                                            "registered to colour, e.g. aligned_depth_to_color)")
        seg = None
        if self.params.use_segmentation:
            seg = self._seg[self._nearest(self._seg, c.stamp_s, "segmentation")][1]
            if seg.shape != c.rgb.shape[:2]:
                raise RosInputError("size_mismatch", f"segmentation {seg.shape} does not match the colour image")
        T = self._pose(c)
        # Depth images up to the matched one are used or can no longer match a later colour image.
        for _ in range(d):
            self._depth.popleft()
            self.rejected["unmatched_depth"] += 1
        self._depth.popleft()
        return Assembled(stamp_s=c.stamp_s, rgb=c.rgb, depth_m=depth, intrinsics=intr, T_world_cam=T,
                         segmentation=seg)

    def _give_up(self, c: _Colour) -> RosInputError:
        reason = c.last_reason or RosInputError("unmatched", "pushed out of the colour queue before it was matched")
        self.rejected[reason.reason] += 1
        return reason

    def poll(self) -> tuple[list[Assembled], list[RosInputError]]:
        """Assemble every colour image that can be; give up on those older than ``max_wait_s`` by the clock."""
        done: list[Assembled] = []
        failed: list[RosInputError] = []
        keep: deque[_Colour] = deque()
        while self._colour:
            c = self._colour.popleft()
            try:
                done.append(self._assemble(c))
                continue
            except RosInputError as exc:
                c.last_reason = exc
            if c.last_reason.reason == "size_mismatch" or self.clock_s - c.stamp_s > self.params.max_wait_s:
                failed.append(self._give_up(c))
            else:
                keep.append(c)
        self._colour = keep
        return done, failed

    def flush(self) -> list[RosInputError]:
        """Give up on every waiting colour image (end of a bag)."""
        out = [self._give_up(c) for c in self._colour]
        self._colour.clear()
        return out
