"""What a key may carry into a node, derived from its configuration, and the pre-decode check of a payload's
declared array shapes and list lengths (a walk of its msgpack headers: nothing of the payload's size is allocated).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from common import keys as K
from common import msgscan
from common.msgscan import ScanError

#: Bytes a message may carry besides its arrays (field names, scalars, intrinsics, the pose): generous.
MESSAGE_OVERHEAD_BYTES = 64 * 1024
#: Longest label text a vocabulary may carry, for its byte bound (the decoder's own string cap is 64 KiB).
MAX_LABEL_BYTES = 1024
#: How many msgpack items the pre-decode shape scan reads at most; a frame has ~40, an observation ~30.
MAX_SCAN_ITEMS = 200_000


@dataclass(frozen=True)
class PayloadLimit:
    """What one key may carry into this node, derived from its configuration (``BusConfig.max_image_*`` etc.).

    ``max_bytes``: the payload's length, checked before the payload is copied out of Zenoh. ``max_axes``: for an
    array field (a path like ``rgb`` or ``observations[].mask``), the largest size of each axis (None: unbounded);
    ``max_items``: for a list field, its longest length. Both are checked on the *declared* shapes and lengths by a
    scan of the msgpack headers, before the decoder allocates anything. ``source`` names the configuration the
    numbers come from, for the rejection reason."""

    max_bytes: int
    max_axes: dict[str, tuple[int | None, ...]] = field(default_factory=dict)
    max_items: dict[str, int] = field(default_factory=dict)
    source: str = ""


def payload_limits(*, image_width: int, image_height: int, labels: int, embedding_dim: int) -> dict[str, PayloadLimit]:
    """Per-key limits for a camera of ``image_width`` x ``image_height`` pixels and a vocabulary of ``labels``
    labels embedded in ``embedding_dim`` dimensions. Keys without a derived limit keep ``common.keys``' bound."""
    w, h, n_labels, dim = image_width, image_height, labels, embedding_dim
    pixels = w * h
    camera = f"camera {w}x{h} (bus.max_image_width/max_image_height)"
    vocab = f"{n_labels} labels of dimension {dim} (bus.max_labels/max_embedding_dim)"

    def capped(rel: str, n: int) -> int:
        return min(K.KEYS[rel].max_bytes, n)

    return {
        K.FRAME: PayloadLimit(
            # rgb uint8 x3, depth float32, segmentation int32
            max_bytes=capped(K.FRAME, pixels * (3 + 4 + 4) + MESSAGE_OVERHEAD_BYTES),
            max_axes={"rgb": (h, w, 3), "depth": (h, w), "segmentation": (h, w)},
            source=camera,
        ),
        K.OBSERVATIONS: PayloadLimit(
            max_bytes=K.KEYS[K.OBSERVATIONS].max_bytes,
            max_axes={"observations[].mask": (h, w), "observations[].points": (pixels, 3),
                      "observations[].f_vis": (dim,), "observations[].f_text": (dim,),
                      "observations[].label_scores": (n_labels,)},
            max_items={"observations": pixels},
            source=f"{camera}; {vocab}",
        ),
        K.VOCABULARY: PayloadLimit(
            max_bytes=capped(K.VOCABULARY, n_labels * (dim * 4 + 4 + MAX_LABEL_BYTES) + MESSAGE_OVERHEAD_BYTES),
            max_axes={"embeddings": (n_labels, dim), "label_log_prior": (n_labels,)},
            max_items={"labels": n_labels},
            source=vocab,
        ),
        K.GRAPH_QUERY: PayloadLimit(
            max_bytes=K.KEYS[K.GRAPH_QUERY].max_bytes,
            max_axes={"embedding": (dim,)},
            source=vocab,
        ),
    }


class _Bin:
    """A bin or long str payload the scan skipped over (only its length is known)."""

    __slots__ = ("nbytes",)

    def __init__(self, nbytes: int) -> None:
        self.nbytes = nbytes


class _HeaderScan:
    """Walks a msgpack payload reading headers and small values only: bin and long str bodies are skipped by
    offset, so nothing of the payload's size is allocated. Finds what ``PayloadLimit`` checks (declared array
    shapes, list lengths) at their field paths."""

    def __init__(self, buf: bytes, limit: PayloadLimit) -> None:
        self.buf = memoryview(buf)
        self.limit = limit
        self.items = 0

    def value(self, pos: int, path: str, depth: int = 0) -> tuple[Any, int]:
        """The item at ``pos``: small values as Python objects, skipped containers and bodies as None/_Bin."""
        self.items += 1
        if self.items > MAX_SCAN_ITEMS or depth > 32:
            raise ScanError("too many or too deeply nested items")
        kind, n, pos = msgscan.header(self.buf, pos)
        if kind in ("int", "scalar"):
            return n, pos
        if kind in ("bin", "str"):
            if pos + n > len(self.buf):
                raise ScanError("truncated")
            if kind == "str" and n <= 64:
                return bytes(self.buf[pos:pos + n]).decode("utf-8", "replace"), pos + n
            return _Bin(n), pos + n
        if kind == "array":
            self._check_items(path, n)
            keep = path.endswith("shape") and n <= 8  # an array's declared shape: the only list the scan keeps
            values: list[Any] = []
            for _ in range(n):
                item, pos = self.value(pos, f"{path}[]", depth + 1)
                if keep:
                    values.append(item)
            return values if keep else None, pos
        entries: dict[Any, Any] = {}
        for _ in range(n):
            key, pos = self.value(pos, path, depth + 1)
            sub = f"{path}.{key}" if path else str(key)
            item, pos = self.value(pos, sub, depth + 1)
            if isinstance(key, str) and key in ("dtype", "shape", "data"):
                entries[key] = item
        if set(entries) == {"dtype", "shape", "data"}:
            self._check_shape(path, entries["shape"])
        return None, pos

    def _check_items(self, path: str, n: int) -> None:
        most = self.limit.max_items.get(path)
        if most is not None and n > most:
            raise ScanError(f"{path}: declares {n} items, more than {most} for {self.limit.source}")

    def _check_shape(self, path: str, shape: Any) -> None:
        axes = self.limit.max_axes.get(path)
        if axes is None or not isinstance(shape, list):
            return  # not a watched array; the decoder checks its shape
        if len(shape) != len(axes) or not all(isinstance(s, int) and s >= 0 for s in shape):
            return  # malformed: the decoder names it
        over = [f"axis {i}: {s} > {a}" for i, (s, a) in enumerate(zip(shape, axes, strict=True))
                if a is not None and s > a]
        if over:
            raise ScanError(f"{path}: declared shape {shape} exceeds {list(axes)} for {self.limit.source} "
                             f"({', '.join(over)})")


def check_declared_shapes(payload: bytes, limit: PayloadLimit) -> str | None:
    """Why ``payload`` declares more than ``limit`` allows (None: within it, or malformed in a way the decoder
    will name). Reads only msgpack headers and small values; never allocates the payload's arrays."""
    scan = _HeaderScan(payload, limit)
    try:
        scan.value(0, "")
    except ScanError as exc:
        text = str(exc)
        return None if text == "truncated" or text.endswith("is not msgpack") else text
    return None
