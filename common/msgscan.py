"""Reading msgpack headers without decoding: the shared walker of the bus's size checks and the codec's
zero-copy path. Pure Python over a ``memoryview``; nothing of a payload's size is allocated.
"""

from __future__ import annotations

# msgpack headers: numbers of a fixed width, and items whose length follows in 1, 2 or 4 bytes.
_FIXED = {0xCA: 4, 0xCB: 8, 0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8, 0xD0: 1, 0xD1: 2, 0xD2: 4, 0xD3: 8}
_SIZED = {0xC4: ("bin", 1), 0xC5: ("bin", 2), 0xC6: ("bin", 4), 0xD9: ("str", 1), 0xDA: ("str", 2),
          0xDB: ("str", 4), 0xDC: ("array", 2), 0xDD: ("array", 4), 0xDE: ("map", 2), 0xDF: ("map", 4)}
_EXT = {0xC7: 1, 0xC8: 2, 0xC9: 4}


class ScanError(Exception):
    """The bytes are not the msgpack the walker expected (truncated, not msgpack, or over a budget)."""


def _uint(buf: memoryview, pos: int, n: int) -> int:
    if pos + n > len(buf):
        raise ScanError("truncated")
    return int.from_bytes(buf[pos:pos + n], "big")


def header(buf: memoryview, pos: int) -> tuple[str, int, int]:
    """(kind, length-or-value, position after the header) of the item at ``pos``.

    kind is one of int, scalar (nil, bool, float; value -1), str, bin (ext bodies count as bin), array, map;
    for str/bin the length is the body's in bytes, for array/map the number of items/entries."""
    if pos >= len(buf):
        raise ScanError("truncated")
    b = buf[pos]
    pos += 1
    if b <= 0x7F:
        return "int", b, pos
    if b >= 0xE0:
        return "int", b - 0x100, pos
    if 0x80 <= b <= 0x8F:
        return "map", b & 0x0F, pos
    if 0x90 <= b <= 0x9F:
        return "array", b & 0x0F, pos
    if 0xA0 <= b <= 0xBF:
        return "str", b & 0x1F, pos
    if b in (0xC0, 0xC2, 0xC3):
        return "scalar", 0, pos
    if b in _FIXED:
        n = _FIXED[b]
        value = _uint(buf, pos, n) if 0xCC <= b <= 0xCF else -1
        return ("int" if 0xCC <= b <= 0xD3 else "scalar"), value, pos + n
    if b in _SIZED:
        kind, n = _SIZED[b]
        return kind, _uint(buf, pos, n), pos + n
    if b in _EXT:  # ext: the decoder refuses it; walkers skip its body (and its type byte)
        n = _EXT[b]
        return "bin", _uint(buf, pos, n), pos + n + 1
    if 0xD4 <= b <= 0xD8:
        return "bin", 1 << (b - 0xD4), pos + 1
    raise ScanError(f"byte 0x{b:02x} is not msgpack")


def skip(buf: memoryview, pos: int, *, budget: int) -> tuple[int, int]:
    """(position after the item at ``pos``, budget left): walks headers only; ``ScanError`` once more than
    ``budget`` items have been read, so that a caller can bound the walk of a long list."""
    pending = 1
    while pending:
        pending -= 1
        budget -= 1
        if budget < 0:
            raise ScanError("over the item budget")
        kind, n, pos = header(buf, pos)
        if kind in ("str", "bin"):
            if pos + n > len(buf):
                raise ScanError("truncated")
            pos += n
        elif kind == "array":
            pending += n
        elif kind == "map":
            pending += 2 * n
    return pos, budget


def short_str(buf: memoryview, pos: int, *, max_len: int = 64) -> tuple[str | None, int]:
    """(the str at ``pos`` if it is one of at most ``max_len`` bytes, else None; position after the item)."""
    kind, n, body = header(buf, pos)
    if kind != "str" or n > max_len:
        return None, skip(buf, pos, budget=64)[0]
    if body + n > len(buf):
        raise ScanError("truncated")
    return bytes(buf[body:body + n]).decode("utf-8", "replace"), body + n
