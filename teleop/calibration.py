"""Per-operator calibration of the exoskeleton's 14 joints.

A guided routine (``ROUTINE``: open hand, fist, thumb flexion sweep, thumb opposition
sweep, spread) is performed once per operator. ``CalibrationRecorder`` collects
``(stamp_s, q14_rad)`` samples per step; the range of each joint is taken from robust
percentiles over all samples::

    q_min[j] = P_lo(q[:, j]),   q_max[j] = P_hi(q[:, j])      (default P_1, P_99)

and a ``Calibration`` normalises each operator joint to its range::

    u = (q - q_min) / (q_max - q_min)        (0 = open/adducted, 1 = closed/abducted)

``Calibration`` is stored per operator in TOML (``save`` / ``load``). ``GuidedCalibration``
runs the routine on a clock: it says which step is current, its instruction, and feeds
the samples (the first ``settle_s`` of each step, the transition, are not recorded).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from hardware import config as hardware_config
from hardware import uhex
from teleop.errors import CalibrationError, TeleopConfigError

_FLEXION = tuple(n for n in uhex.JOINT_NAMES if n.endswith("Flexion"))
_THUMB = tuple(n for n in uhex.JOINT_NAMES if n.startswith("Thumb_"))


@dataclass(frozen=True)
class CalibrationStep:
    """One step of the routine.

    ``joints``: the joints the step exercises (its progress is their mean normalised
    value). ``thumb_start`` / ``thumb_end``: the SVH thumb posture, normalised
    (Thumb_Flexion, Thumb_Opposition) in [0, 1], that corresponds to the start and the end
    of the step (used to fit the thumb mapping), or ``None`` if the step says nothing
    about the thumb.
    """

    name: str
    instruction: str
    duration_s: float
    joints: tuple[str, ...]
    thumb_start: tuple[float, float] | None = None
    thumb_end: tuple[float, float] | None = None


ROUTINE: tuple[CalibrationStep, ...] = (
    CalibrationStep(
        "open_hand",
        "Open your hand fully: fingers straight and together, thumb straight beside the index. Hold still.",
        3.0, _FLEXION, (0.0, 0.0), (0.0, 0.0),
    ),
    CalibrationStep(
        "fist",
        "Close a firm fist, thumb wrapped over the middle phalanges of index and middle. Hold still.",
        3.0, _FLEXION, (0.9, 0.6), (0.9, 0.6),
    ),
    CalibrationStep(
        "thumb_flexion",
        "Fingers open. Slowly bend the thumb's MCP and IP joints from straight to fully bent; hold there for a second.",
        4.0, ("Thumb_MCP_Flexion", "Thumb_IP_Flexion"), (0.0, 0.0), (1.0, 0.0),
    ),
    CalibrationStep(
        "thumb_opposition",
        "Fingers open, thumb straight. Slowly move the thumb tip across the palm to the base of the little finger; hold there for a second.",
        4.0, ("Thumb_CMC_Flexion", "Thumb_CMC_Abduction"), (0.0, 0.0), (0.3, 1.0),
    ),
    CalibrationStep(
        "spread",
        "Fingers straight. Spread them as wide as you can, then bring them together, twice; move the thumb sideways too.",
        4.0, ("Index_MCP_Abduction", "Thumb_MCP_Abduction"),
    ),
)
STEP_NAMES: tuple[str, ...] = tuple(s.name for s in ROUTINE)

_OPERATOR_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def toml_value(value) -> str:
    """A Python value (str, bool, int, float, sequence of those) as a TOML literal."""
    if isinstance(value, str):
        text = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t")
        return '"' + text + '"'
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return "inf" if v == math.inf else "-inf" if v == -math.inf else "nan" if v != v else repr(v)
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def read_toml_table(path: str | Path, table: str, what: str) -> dict:
    """The ``[table]`` of a TOML file (``{}`` if absent); ``TeleopConfigError`` naming
    ``what`` when the file cannot be read or parsed. Shared by the teleop law configs."""
    return hardware_config.read_toml_table(path, table, what=f"{what} config", error=TeleopConfigError)


@dataclass(frozen=True)
class Calibration:
    """Ranges of one operator's 14 exoskeleton joints [rad], ``uhex.JOINT_NAMES`` order."""

    operator: str
    q_min_rad: np.ndarray
    q_max_rad: np.ndarray
    created_utc: str = ""
    steps: tuple[str, ...] = ()
    n_samples: int = 0
    min_range_rad: float = 0.05

    def __post_init__(self) -> None:
        if not _OPERATOR_RE.match(self.operator):
            raise CalibrationError(
                f"operator name {self.operator!r}: use 1-64 letters, digits, '_', '-' or '.' (it names the file)"
            )
        for name in ("q_min_rad", "q_max_rad"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (uhex.N_JOINTS,) or not np.all(np.isfinite(v)):
                raise CalibrationError(f"Calibration.{name}: expected {uhex.N_JOINTS} finite angles [rad], got {v.tolist()}")
            object.__setattr__(self, name, v)
        span = self.q_max_rad - self.q_min_rad
        small = np.flatnonzero(span < self.min_range_rad)
        if small.size:
            detail = ", ".join(f"{uhex.JOINT_NAMES[i]} ({span[i]:.3f} rad)" for i in small)
            steps = ", ".join(s.name for s in ROUTINE if any(uhex.JOINT_NAMES[i] in s.joints for i in small))
            raise CalibrationError(
                f"calibration of {self.operator!r}: joints moved less than {self.min_range_rad} rad: {detail}; "
                f"repeat the steps that exercise them ({steps or 'any'}) with larger motions"
            )
        object.__setattr__(self, "steps", tuple(self.steps))

    @property
    def span_rad(self) -> np.ndarray:
        """``q_max - q_min`` (14,) [rad]."""
        return self.q_max_rad - self.q_min_rad

    def normalise(self, q14_rad, clip: bool = True) -> np.ndarray:
        """``(q - q_min) / (q_max - q_min)`` (..., 14), clipped to [0, 1] unless ``clip=False``."""
        q = np.asarray(q14_rad, dtype=float)
        if q.shape[-1:] != (uhex.N_JOINTS,):
            raise CalibrationError(f"expected {uhex.N_JOINTS} joint angles in the last axis, got shape {q.shape}")
        u = (q - self.q_min_rad) / self.span_rad
        return np.clip(u, 0.0, 1.0) if clip else u

    @classmethod
    def nominal(cls, operator: str = "nominal") -> "Calibration":
        """Typical adult ranges (flexion 0 to 80-100 deg, abductions ±20 deg): a starting
        point for simulation or an operator not yet calibrated (log that it is used)."""
        special = {
            "Thumb_CMC_Flexion": (-0.2, 0.8), "Thumb_CMC_Abduction": (0.0, 0.9),
            "Thumb_MCP_Flexion": (0.0, 1.0), "Thumb_MCP_Abduction": (-0.15, 0.15),
            "Thumb_IP_Flexion": (0.0, 1.4), "Index_MCP_Abduction": (-0.1, 0.35),
        }
        ranges = [special.get(n, (0.0, 1.6) if "MCP" in n else (0.0, 1.75)) for n in uhex.JOINT_NAMES]
        lo, hi = np.array(ranges).T
        return cls(operator, lo, hi, created_utc="nominal")

    def to_toml(self) -> str:
        lines = [
            "# exograsp operator calibration: U-HEx joint ranges [rad]",
            "[calibration]",
            "version = 1",
            f"operator = {toml_value(self.operator)}",
            f"created_utc = {toml_value(self.created_utc)}",
            f"steps = {toml_value(list(self.steps))}",
            f"n_samples = {int(self.n_samples)}",
            f"min_range_rad = {toml_value(self.min_range_rad)}",
        ]
        for i, name in enumerate(uhex.JOINT_NAMES):
            lines += ["", f"[calibration.joints.{name}]", f"min_rad = {toml_value(self.q_min_rad[i])}", f"max_rad = {toml_value(self.q_max_rad[i])}"]
        return "\n".join(lines) + "\n"

    @classmethod
    def from_toml(cls, text: str, source: str = "<string>") -> "Calibration":
        try:
            data = tomllib.loads(text)["calibration"]
            joints = data["joints"]
        except (tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
            raise CalibrationError(f"{source}: not a calibration file ({exc}); expected a [calibration] table with [calibration.joints.<name>]") from None
        unknown = sorted(set(joints) - set(uhex.JOINT_NAMES))
        missing = [n for n in uhex.JOINT_NAMES if n not in joints]
        if unknown or missing:
            raise CalibrationError(
                f"{source}: joint tables must be exactly {', '.join(uhex.JOINT_NAMES)}; "
                f"missing {missing}, unknown {unknown}"
            )
        try:
            lo = [float(joints[n]["min_rad"]) for n in uhex.JOINT_NAMES]
            hi = [float(joints[n]["max_rad"]) for n in uhex.JOINT_NAMES]
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{source}: every joint table needs numeric min_rad and max_rad ({exc!r})") from None
        return cls(
            operator=str(data.get("operator", "")), q_min_rad=np.array(lo), q_max_rad=np.array(hi),
            created_utc=str(data.get("created_utc", "")), steps=tuple(data.get("steps", ())),
            n_samples=int(data.get("n_samples", 0)), min_range_rad=float(data.get("min_range_rad", 0.05)),
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_toml())
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise CalibrationError(f"cannot read calibration {path}: {exc.strerror}; run the calibration routine first") from None
        return cls.from_toml(text, source=str(path))


def calibration_path(operator: str, root: str | Path | None = None) -> Path:
    """Where an operator's calibration lives: ``<root>/<operator>.toml``
    (default root ``~/.exograsp/operators``)."""
    if not _OPERATOR_RE.match(operator):
        raise CalibrationError(f"operator name {operator!r}: use 1-64 letters, digits, '_', '-' or '.'")
    base = Path(root) if root is not None else Path.home() / ".exograsp" / "operators"
    return base / f"{operator}.toml"


@dataclass(frozen=True)
class CalibrationConfig:
    """Recording settings: percentiles of the robust range (default 1 / 99), minimum
    samples per step (default 20: 0.2 s at 100 Hz), minimum range per joint (0.05 rad),
    transition time ignored at the start of each guided step (0.5 s)."""

    lower_percentile: float = 1.0
    upper_percentile: float = 99.0
    min_samples_per_step: int = 20
    min_range_rad: float = 0.05
    settle_s: float = 0.5


class CalibrationRecorder:
    """Collects ``(stamp_s, q14_rad)`` samples per routine step (pure, no clock, no bus)."""

    def __init__(self, config: CalibrationConfig | None = None, routine: tuple[CalibrationStep, ...] = ROUTINE) -> None:
        self.config = config or CalibrationConfig()
        self.routine = routine
        self._steps = {s.name: s for s in routine}
        self._stamps: dict[str, list[float]] = {s.name: [] for s in routine}
        self._q: dict[str, list[np.ndarray]] = {s.name: [] for s in routine}
        self.rejected = 0

    def step(self, name: str) -> CalibrationStep:
        try:
            return self._steps[name]
        except KeyError:
            raise CalibrationError(f"unknown calibration step {name!r}; valid: {', '.join(self._steps)}") from None

    def add(self, step: str, stamp_s: float, q14_rad) -> None:
        """Record one sample of ``step``; a NaN/infinite or wrongly sized sample is
        rejected with ``CalibrationError`` (and counted in ``rejected``)."""
        self.step(step)
        q = np.asarray(q14_rad, dtype=float).reshape(-1)
        if q.shape != (uhex.N_JOINTS,) or not np.all(np.isfinite(q)) or not math.isfinite(stamp_s):
            self.rejected += 1
            raise CalibrationError(f"calibration sample of {step!r}: expected {uhex.N_JOINTS} finite angles and a finite stamp, got {q14_rad!r} at {stamp_s!r}")
        self._stamps[step].append(float(stamp_s))
        self._q[step].append(q)

    def samples(self, step: str) -> np.ndarray:
        """Samples of one step (N, 14) [rad]."""
        self.step(step)
        return np.array(self._q[step]).reshape(-1, uhex.N_JOINTS)

    def counts(self) -> dict[str, int]:
        return {name: len(q) for name, q in self._q.items()}

    def missing_steps(self) -> list[str]:
        """Steps with fewer than ``min_samples_per_step`` samples."""
        return [n for n, c in self.counts().items() if c < self.config.min_samples_per_step]

    def calibration(self, operator: str) -> Calibration:
        """The operator's ``Calibration`` from every recorded sample (robust percentiles)."""
        missing = self.missing_steps()
        if missing:
            counts = self.counts()
            raise CalibrationError(
                "calibration incomplete: steps " + ", ".join(f"{m} ({counts[m]} samples)" for m in missing)
                + f" need at least {self.config.min_samples_per_step} samples each; repeat them"
            )
        q = np.concatenate([self.samples(s.name) for s in self.routine])
        lo = np.percentile(q, self.config.lower_percentile, axis=0)
        hi = np.percentile(q, self.config.upper_percentile, axis=0)
        return Calibration(
            operator, lo, hi, created_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"),
            steps=tuple(s.name for s in self.routine), n_samples=len(q), min_range_rad=self.config.min_range_rad,
        )


@dataclass
class GuidedCalibration:
    """Runs ``recorder.routine`` on a clock: step ``i`` spans ``duration_s`` after the
    previous; samples inside a step's first ``settle_s`` are not recorded.

    ``update(stamp_s, q14_rad)`` returns the current step (``None`` once done)."""

    recorder: CalibrationRecorder
    start_s: float | None = None
    _bounds: list[tuple[float, float, CalibrationStep]] = field(default_factory=list)

    def start(self, stamp_s: float) -> CalibrationStep:
        self.start_s, t = float(stamp_s), float(stamp_s)
        self._bounds = []
        for s in self.recorder.routine:
            self._bounds.append((t, t + s.duration_s, s))
            t += s.duration_s
        return self.recorder.routine[0]

    @property
    def end_s(self) -> float:
        if not self._bounds:
            raise CalibrationError("GuidedCalibration: call start(stamp_s) first")
        return self._bounds[-1][1]

    def span(self, stamp_s: float) -> tuple[float, float, CalibrationStep] | None:
        """``(t0_s, t1_s, step)``: the step under way at ``stamp_s`` and its time span
        (None before the start and once the routine is done)."""
        if not self._bounds:
            raise CalibrationError("GuidedCalibration: call start(stamp_s) first")
        return next((b for b in self._bounds if b[0] <= stamp_s < b[1]), None)

    def current(self, stamp_s: float) -> CalibrationStep | None:
        span = self.span(stamp_s)
        return None if span is None else span[2]

    def update(self, stamp_s: float, q14_rad) -> CalibrationStep | None:
        span = self.span(stamp_s)
        if span is None:
            return None
        t0, _, step = span
        if stamp_s - t0 >= self.recorder.config.settle_s:
            self.recorder.add(step.name, stamp_s, q14_rad)
        return step

    def done(self, stamp_s: float) -> bool:
        return stamp_s >= self.end_s
