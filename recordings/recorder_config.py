"""The recorder's settings (``RecorderConfig``): from code, a dict or a TOML table."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Mapping

from hardware.config import read_toml_table
from recordings.errors import RecordingError


@dataclass(frozen=True)
class RecorderConfig:
    """Recorder settings.

    key_expr: what to subscribe to (default every exograsp topic).
    compression: "zstd" (default), "lz4" or "none".
    chunk_size_bytes: a chunk closes when this much (uncompressed) is buffered (256 KiB).
    flush_period_s: a chunk also closes at least this often (0.25 s): the kill -9 loss bound.
    queue_size: messages the callback may queue ahead of the writer before it drops (200 000).
    validate: reject malformed payloads (True; ``recordings.cdr_check.check_payload``), so the
        file stays readable by every MCAP/ROS 2 tool.
    fsync: also fsync at each flush (survives power loss, not only process death).
    extra_topics: key → msg_type for topics outside ``teleop.bus.topics.TOPICS``.
    """

    key_expr: str = "exograsp/**"
    compression: str = "zstd"
    chunk_size_bytes: int = 256 * 1024
    flush_period_s: float = 0.25
    queue_size: int = 200_000
    validate: bool = True
    fsync: bool = False
    extra_topics: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, values: Mapping[str, object]) -> "RecorderConfig":
        """From a TOML table such as ``[recorder] compression = "lz4"``; unknown keys are errors."""
        valid = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - valid)
        if unknown:
            raise RecordingError(f"unknown recorder settings {unknown}; valid: {', '.join(sorted(valid))}")
        return cls(**values)

    @classmethod
    def from_toml(cls, path: str | Path) -> "RecorderConfig":
        """The ``[recorder]`` table of a TOML file (or the whole file when it has none)."""
        return cls.from_dict(read_toml_table(path, "recorder", what="recorder config",
                                             error=RecordingError, fallback_to_top=True))

    def __post_init__(self) -> None:
        if not self.flush_period_s > 0:
            raise RecordingError(f"flush_period_s must be > 0 s, got {self.flush_period_s}")
        if self.queue_size < 1 or self.chunk_size_bytes < 1:
            raise RecordingError(f"queue_size and chunk_size_bytes must be >= 1, got {self.queue_size}, "
                                 f"{self.chunk_size_bytes}")
