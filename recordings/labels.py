"""What a user may type as a label, an outcome or a session id, checked before anything is written.

- **labels**: a Feix grasp (``feix_11_power_sphere``, or its name ``power_sphere``, or its id
  ``11``) or an open configuration (``open_spread``) from the posture files of
  ``sim_backend/postures``; returned in the canonical ``feix_NN_name`` / ``open_name`` form
  that the recorded events carry.
- **outcomes**: ``OUTCOMES`` (what the operator keys, the virtual operator and the episode
  builder write).
- **session ids**: 1-64 of ``A-Z a-z 0-9 . _ -``, not starting with ``.`` or ``-``: a file
  name, never a path.
- free text (metadata values shown by ``info``): printable, at most ``MAX_TEXT`` characters.
"""

from __future__ import annotations

import functools
import math
import re

from recordings.errors import RecordingError

OUTCOMES = ("success", "failure", "no_grasp", "not_settled", "interrupted", "incomplete", "discarded",
            "unknown")
MAX_TEXT = 200
_SESSION_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,63}")


@functools.lru_cache(maxsize=1)
def _library():
    from sim_backend.postures.loader import PostureLibrary  # the posture files are the one list

    return PostureLibrary()


def valid_labels() -> list[str]:
    lib = _library()
    grasps = sorted(lib.grasps.values(), key=lambda g: g.id)
    return [g.label for g in grasps] + [p.label for p in lib.open.values()]


def canonical_label(text: str, what: str = "label") -> str:
    """The canonical label of ``text`` (a Feix label, name or id, or an open configuration)."""
    check_text(text, what)
    key = text.strip()
    lib = _library()
    for g in lib.grasps.values():
        if key in (g.name, g.label, str(g.id)):
            return g.label
    for p in lib.open.values():
        if key in (p.name, p.label):
            return p.label
    raise RecordingError(f"{what} {key!r} is not a Feix grasp or open configuration; valid: "
                         f"{', '.join(valid_labels())} (a grasp's name or Feix id works too)")


def label_key(text: str) -> str:
    """The canonical form of a recorded label when it names a known posture, else ``text``
    (so filters match ``tripod`` and ``feix_14_tripod`` alike)."""
    try:
        return canonical_label(text)
    except RecordingError:
        return text


def check_outcome(text: str, what: str = "outcome") -> str:
    check_text(text, what)
    if text not in OUTCOMES:
        raise RecordingError(f"{what} {text!r} is unknown; valid: {', '.join(OUTCOMES)}")
    return text


def check_text(text: str, what: str, max_len: int = MAX_TEXT) -> str:
    """``text`` when it is non-empty, printable (no newline, no escape) and at most ``max_len``."""
    if not isinstance(text, str) or not text.strip():
        raise RecordingError(f"{what} must be a non-empty text")
    if len(text) > max_len:
        raise RecordingError(f"{what} is {len(text)} characters long; at most {max_len}")
    if not text.isprintable():
        bad = next(c for c in text if not c.isprintable())
        raise RecordingError(f"{what} holds the non-printable character {bad!r}; use printable characters only")
    return text


def check_session_id(text: str) -> str:
    """A session id usable as a file name (see the module docstring)."""
    if not isinstance(text, str) or not _SESSION_ID.fullmatch(text):
        raise RecordingError(f"session id {text!r}: use 1-64 of A-Z a-z 0-9 . _ - (not starting with . or -): "
                             "it names a file, never a path")
    return text


def check_seconds(value: float | None, what: str, *, positive: bool = False, nonnegative: bool = False) -> float | None:
    """``value`` (None passes) when finite, and > 0 with ``positive``, >= 0 with ``nonnegative``."""
    if value is None:
        return None
    if not math.isfinite(value):
        raise RecordingError(f"{what} must be a finite number of seconds, got {value}")
    if positive and value <= 0:
        raise RecordingError(f"{what} must be > 0 s, got {value}")
    if nonnegative and value < 0:
        raise RecordingError(f"{what} must be >= 0 s, got {value}")
    return value
