"""Where a session's files go: one function for every path derived from ``OUT`` and the
session id, one for the operator's calibration file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class SessionPaths:
    """``OUT/<id>.mcap`` (recording), ``OUT/<id>.spec.toml`` (the effective spec),
    ``OUT/<id>.logs/`` (one log per node process, the recorder's metadata file)."""

    recording: Path
    spec: Path
    logs: Path

    @property
    def metadata(self) -> Path:
        return self.logs / "metadata.toml"


def session_paths(out_dir: str | Path, session_id: str) -> SessionPaths:
    out = Path(out_dir)
    return SessionPaths(out / f"{session_id}.mcap", out / f"{session_id}.spec.toml", out / f"{session_id}.logs")


def calibration_path(spec) -> Path:
    """``<operator.calibration_dir>/<operator.id>.toml``."""
    return Path(spec.operator.calibration_dir) / f"{spec.operator.id}.toml"
