"""Joint mapping: 14 operator joints (U-HEx) → 9 SVH channel targets.

Each operator joint is first normalised to its calibrated range, ``u = (q - q_min) /
(q_max - q_min)`` clipped to [0, 1] (``teleop.calibration``). The SVH targets, also
normalised (``y = (q_svh - lower) / (upper - lower)``), are one linear map::

    y = A u + c,     q_svh = lower + (upper - lower) * y,  clipped to the SVH ranges

with, by kinematic symmetry (direct):
  Index/Middle_Finger_Proximal = u[MCP],  Index/Middle_Finger_Distal = u[PIP],
  Ring_Finger = w_mcp u[Ring MCP] + w_pip u[Ring PIP],  Pinky likewise (Little),
  Finger_Spread = u[Index_MCP_Abduction]  (the little finger's abduction is not sensed),
and for the thumb, whose kinematics differ, linear combinations of the 5 thumb joints::

  [Thumb_Flexion, Thumb_Opposition] = C (2, 5) @ u_thumb + b (2,)

``fit_thumb_coefficients`` fits ``C, b`` by least squares from calibration data so that
the operator's thumb workspace maps onto the SVH's. The mapping's Jacobian
``d q_svh / d q14 = diag(upper - lower) A diag(1 / span)`` (9, 14) is what force
reflection transposes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hardware import svh, uhex
from hardware.types import Applied, check_hand_targets
from teleop.calibration import Calibration, CalibrationRecorder, read_toml_table, toml_value
from teleop.errors import CalibrationError, TeleopConfigError
from teleop.filters import FilterConfig, TargetFilter

THUMB_JOINTS: tuple[str, ...] = tuple(n for n in uhex.JOINT_NAMES if n.startswith("Thumb_"))
THUMB_CHANNELS: tuple[str, str] = ("Thumb_Flexion", "Thumb_Opposition")
_J = uhex.JOINT_NAMES.index
_C = svh.CHANNEL_NAMES.index
_SVH_SPAN = svh.CHANNEL_UPPER_RAD - svh.CHANNEL_LOWER_RAD


@dataclass(frozen=True)
class MappingConfig:
    """Coefficients of the joint mapping (normalised units, see module docstring).

    Defaults: thumb flexion = 0.2 CMC flexion + 0.4 MCP flexion + 0.4 IP flexion;
    thumb opposition = 0.4 CMC flexion + 0.6 CMC abduction (rows sum to 1, so the
    calibrated extremes reach the SVH extremes); ring and pinky average MCP and PIP;
    targets low-passed at 8 Hz and rate limited to 4 rad/s.
    """

    thumb_coefficients: tuple[tuple[float, ...], tuple[float, ...]] = (
        (0.2, 0.0, 0.4, 0.0, 0.4),
        (0.4, 0.6, 0.0, 0.0, 0.0),
    )
    thumb_offset: tuple[float, float] = (0.0, 0.0)
    ring_weights: tuple[float, float] = (0.5, 0.5)
    little_weights: tuple[float, float] = (0.5, 0.5)
    filter: FilterConfig = field(default_factory=FilterConfig)

    def __post_init__(self) -> None:
        c = np.asarray(self.thumb_coefficients, dtype=float)
        if c.shape != (2, len(THUMB_JOINTS)) or not np.all(np.isfinite(c)):
            raise TeleopConfigError(
                f"MappingConfig.thumb_coefficients: expected 2 rows ({', '.join(THUMB_CHANNELS)}) of "
                f"{len(THUMB_JOINTS)} finite numbers ({', '.join(THUMB_JOINTS)}), got {self.thumb_coefficients!r}"
            )
        object.__setattr__(self, "thumb_coefficients", tuple(tuple(float(x) for x in row) for row in c))
        for name, n in (("thumb_offset", 2), ("ring_weights", 2), ("little_weights", 2)):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise TeleopConfigError(f"MappingConfig.{name}: expected {n} finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))

    @classmethod
    def from_dict(cls, data: dict) -> "MappingConfig":
        """From the ``[mapping]`` table (see ``to_toml`` for the layout)."""
        valid = {"thumb", "ring_weights", "little_weights", "filter"}
        if set(data) - valid:
            raise TeleopConfigError(f"[mapping]: unknown keys {sorted(set(data) - valid)}; valid: {sorted(valid)}")
        kw: dict = {}
        thumb = data.get("thumb", {})
        if set(thumb) - {"joints", "flexion", "opposition", "offset"}:
            raise TeleopConfigError(f"[mapping.thumb]: unknown keys {sorted(set(thumb) - {'joints', 'flexion', 'opposition', 'offset'})}")
        if "joints" in thumb and tuple(thumb["joints"]) != THUMB_JOINTS:
            raise TeleopConfigError(f"[mapping.thumb] joints must be {list(THUMB_JOINTS)} (column order), got {thumb['joints']}")
        if "flexion" in thumb or "opposition" in thumb:
            d = cls.thumb_coefficients
            kw["thumb_coefficients"] = (tuple(thumb.get("flexion", d[0])), tuple(thumb.get("opposition", d[1])))
        if "offset" in thumb:
            kw["thumb_offset"] = tuple(thumb["offset"])
        for key in ("ring_weights", "little_weights"):
            if key in data:
                kw[key] = tuple(data[key])
        if "filter" in data:
            kw["filter"] = FilterConfig.from_dict(data["filter"])
        return cls(**kw)

    @classmethod
    def from_toml(cls, path: str | Path) -> "MappingConfig":
        """From the ``[mapping]`` table of a TOML file."""
        return cls.from_dict(read_toml_table(path, "mapping", "mapping"))

    def to_toml(self) -> str:
        f = self.filter
        return "\n".join([
            "[mapping]",
            f"ring_weights = {toml_value(self.ring_weights)}  # MCP, PIP",
            f"little_weights = {toml_value(self.little_weights)}",
            "",
            "[mapping.thumb]  # normalised: [Thumb_Flexion, Thumb_Opposition] = C @ u_thumb + offset",
            f"joints = {toml_value(THUMB_JOINTS)}",
            f"flexion = {toml_value(self.thumb_coefficients[0])}",
            f"opposition = {toml_value(self.thumb_coefficients[1])}",
            f"offset = {toml_value(self.thumb_offset)}",
            "",
            "[mapping.filter]  # 0 turns a stage off",
            f"cutoff_hz = {toml_value(float(f.cutoff_hz or 0.0))}",
            f"rate_limit_rad_s = {toml_value(float(f.rate_limit_rad_s or 0.0))}",
        ]) + "\n"


def linear_map(config: MappingConfig) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (9, 14) and ``c`` (9,) of ``y = A u + c`` in normalised units."""
    a, c = np.zeros((svh.N_CHANNELS, uhex.N_JOINTS)), np.zeros(svh.N_CHANNELS)
    for finger in ("Index", "Middle"):
        a[_C(f"{finger}_Finger_Proximal"), _J(f"{finger}_MCP_Flexion")] = 1.0
        a[_C(f"{finger}_Finger_Distal"), _J(f"{finger}_PIP_Flexion")] = 1.0
    for channel, finger, w in (("Ring_Finger", "Ring", config.ring_weights), ("Pinky", "Little", config.little_weights)):
        a[_C(channel), _J(f"{finger}_MCP_Flexion")] = w[0]
        a[_C(channel), _J(f"{finger}_PIP_Flexion")] = w[1]
    a[_C("Finger_Spread"), _J("Index_MCP_Abduction")] = 1.0
    thumb_cols = [_J(n) for n in THUMB_JOINTS]
    for row, channel in enumerate(THUMB_CHANNELS):
        a[_C(channel), thumb_cols] = config.thumb_coefficients[row]
        c[_C(channel)] = config.thumb_offset[row]
    return a, c


class JointMapping:
    """Operator joints → SVH channel targets for one calibrated operator."""

    def __init__(self, calibration: Calibration, config: MappingConfig | None = None) -> None:
        self.calibration = calibration
        self.config = config or MappingConfig()
        self.a, self.c = linear_map(self.config)
        self.filter = TargetFilter(self.config.filter)
        self.last_clipped = np.zeros(svh.N_CHANNELS, dtype=bool)

    def map(self, q14_rad) -> np.ndarray:
        """Channel targets (9,) [rad] in ``svh.CHANNEL_NAMES`` order, clipped to the SVH
        ranges (``last_clipped`` says which channels were)."""
        q = np.asarray(q14_rad, dtype=float).reshape(-1)
        if q.shape != (uhex.N_JOINTS,):
            raise TeleopConfigError(f"JointMapping.map: expected {uhex.N_JOINTS} joint angles (uhex.JOINT_NAMES), got {q.size}")
        y = self.a @ self.calibration.normalise(q) + self.c
        applied = check_hand_targets(svh.CHANNEL_LOWER_RAD + _SVH_SPAN * y)
        self.last_clipped = applied.clipped
        return applied.values

    def command(self, q14_rad, dt_s: float) -> Applied:
        """Mapped, low-passed and rate-limited targets for one teleop cycle of ``dt_s``."""
        return self.smooth(self.map(q14_rad), dt_s)

    def smooth(self, mapped_rad: np.ndarray, dt_s: float) -> Applied:
        """One filter step towards already mapped targets (9,) [rad] (``map``)."""
        return check_hand_targets(self.filter.step(mapped_rad, dt_s))

    def jacobian(self) -> np.ndarray:
        """``d q_svh / d q14`` (9, 14) [rad/rad] inside the ranges (clipping ignored)."""
        return (_SVH_SPAN[:, None] * self.a) / self.calibration.span_rad[None, :]


@dataclass(frozen=True)
class ThumbFit:
    """Result of ``fit_thumb_coefficients``: ``coefficients`` (2, 5), ``offset`` (2,),
    ``rms_error`` (2,) and ``coverage`` (2,) (span of the fitted targets over the data, as
    a fraction of the SVH range) in normalised units, ``clipped_fraction`` (2,) of the data
    whose fitted target leaves the SVH range."""

    coefficients: np.ndarray
    offset: np.ndarray
    rms_error: np.ndarray
    coverage: np.ndarray
    clipped_fraction: np.ndarray

    def apply_to(self, config: MappingConfig) -> MappingConfig:
        return dataclasses.replace(
            config, thumb_coefficients=tuple(map(tuple, self.coefficients)), thumb_offset=tuple(self.offset)
        )


def fit_thumb_coefficients(q_thumb_rad, target_rad, calibration: Calibration, weights=None, ridge: float = 1e-3) -> ThumbFit:
    """Least-squares thumb coefficients from paired samples.

    ``q_thumb_rad`` (N, 5) operator thumb joints (``THUMB_JOINTS`` order), ``target_rad``
    (N, 2) the SVH thumb targets they should produce. Both sides are normalised (by the
    operator's calibrated ranges and by the SVH ranges), then
    ``min_{C,b} sum_i w_i ||C u_i + b - y_i||^2 + ridge (sum_i w_i) ||C||^2`` is solved in
    closed form. The ridge (relative to the total weight, default 1e-3) keeps a thumb joint
    that barely moved during the routine from fitting its noise; ``ridge=0`` is plain LS.
    """
    q = np.asarray(q_thumb_rad, dtype=float)
    y_rad = np.asarray(target_rad, dtype=float)
    n_thumb = len(THUMB_JOINTS)
    if q.ndim != 2 or q.shape[1] != n_thumb or y_rad.shape != (q.shape[0], 2):
        raise CalibrationError(f"fit_thumb_coefficients: expected q (N, {n_thumb}) and targets (N, 2), got {q.shape} and {y_rad.shape}")
    if q.shape[0] < n_thumb + 1:
        raise CalibrationError(f"fit_thumb_coefficients: need at least {n_thumb + 1} samples, got {q.shape[0]}")
    cols = [_J(n) for n in THUMB_JOINTS]
    u = (q - calibration.q_min_rad[cols]) / calibration.span_rad[cols]
    ch = [_C(n) for n in THUMB_CHANNELS]
    y = (y_rad - svh.CHANNEL_LOWER_RAD[ch]) / _SVH_SPAN[ch]
    w = np.ones(len(u)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    x = np.hstack([u, np.ones((len(u), 1))])
    sw = np.sqrt(w)[:, None]
    if np.any(w < 0) or w.shape != (len(u),) or not ridge >= 0:
        raise CalibrationError(f"fit_thumb_coefficients: expected {len(u)} weights >= 0 and ridge >= 0")
    reg = np.sqrt(ridge * w.sum()) * np.eye(n_thumb + 1)[:n_thumb]  # no penalty on the offset
    lhs = np.vstack([sw * x, reg])
    rhs = np.vstack([sw * y, np.zeros((n_thumb, 2))])
    theta, _res, rank, _sv = np.linalg.lstsq(lhs, rhs, rcond=None)
    if rank < n_thumb + 1:
        raise CalibrationError("fit_thumb_coefficients: the thumb samples do not span the thumb joints; repeat the thumb sweeps")
    fitted = x @ theta
    return ThumbFit(
        coefficients=theta[:n_thumb].T.copy(), offset=theta[n_thumb].copy(),
        rms_error=np.sqrt(np.mean((fitted - y) ** 2, axis=0)),
        coverage=np.ptp(np.clip(fitted, 0, 1), axis=0),
        clipped_fraction=np.mean((fitted < 0) | (fitted > 1), axis=0),
    )


def thumb_fit_data(recorder: CalibrationRecorder, calibration: Calibration):
    """Pairs for ``fit_thumb_coefficients`` from a recorded routine: ``(q_thumb_rad (N, 5),
    target_rad (N, 2), weights (N,))``. Each sample of a step with thumb anchors targets
    ``start + p (end - start)``, ``p`` the step's progress (mean normalised value of the
    joints it exercises), so the extremes of each sweep map to the SVH's; each step
    weighs the same in total."""
    cols = [_J(n) for n in THUMB_JOINTS]
    ch = [_C(n) for n in THUMB_CHANNELS]
    qs, ys, ws = [], [], []
    for step in recorder.routine:
        q = recorder.samples(step.name)
        if step.thumb_start is None or not len(q):
            continue
        p = calibration.normalise(q)[:, [_J(n) for n in step.joints]].mean(axis=1)
        if step.thumb_start == step.thumb_end:
            p = np.zeros(len(q))
        y_norm = np.asarray(step.thumb_start) + p[:, None] * (np.asarray(step.thumb_end) - np.asarray(step.thumb_start))
        qs.append(q[:, cols])
        ys.append(svh.CHANNEL_LOWER_RAD[ch] + _SVH_SPAN[ch] * y_norm)
        ws.append(np.full(len(q), 1.0 / len(q)))
    if not qs:
        raise CalibrationError("thumb_fit_data: no thumb samples recorded; run the thumb steps of the routine")
    return np.concatenate(qs), np.concatenate(ys), np.concatenate(ws)
