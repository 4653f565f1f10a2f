"""Structured logging: one line per event, as text (``ts level service message k=v``) or JSON lines."""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import Any

_FIELDS = "fields"


class _Formatter(logging.Formatter):
    def __init__(self, service: str, json_lines: bool) -> None:
        super().__init__()
        self.service = service
        self.json_lines = json_lines

    def format(self, record: logging.LogRecord) -> str:
        fields: dict[str, Any] = getattr(record, _FIELDS, {}) or {}
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z"
        if self.json_lines:
            doc = {"ts": ts, "level": record.levelname, "service": self.service, "logger": record.name,
                   "msg": record.getMessage(), **fields}
            if record.exc_info:
                doc["exc"] = self.formatException(record.exc_info)
            return json.dumps(doc, default=str)
        kv = " ".join(f"{k}={v}" for k, v in fields.items())
        line = f"{ts} {record.levelname:<7} {self.service} {record.getMessage()}" + (f" {kv}" if kv else "")
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


def setup_logging(service: str, *, level: str = "INFO", json_lines: bool = False) -> logging.Logger:
    """Configure the root logger of a service process (stderr, one line per event) and return its logger."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(service, json_lines))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    return logging.getLogger(f"scout.{service}")


def kv(**fields: Any) -> dict[str, Any]:
    """``extra=`` argument carrying structured fields: ``log.info("goal sent", extra=kv(goal_id=3))``."""
    return {_FIELDS: fields}
