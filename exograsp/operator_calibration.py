"""The operator's calibration over the bus and on disk: ``CalibrationCollector`` runs the
guided routine (``teleop.calibration.ROUTINE``) on EXO_JOINT_STATES; ``save_calibration`` /
``load_calibration`` keep one TOML per operator (calibration ranges + fitted mapping)."""

from __future__ import annotations

import logging
from pathlib import Path

from hardware import uhex
from hardware.clock import Clock
from teleop.bus import codec, topics
from teleop.calibration import Calibration, CalibrationConfig, CalibrationRecorder, GuidedCalibration
from teleop.errors import CalibrationError
from teleop.mapping import MappingConfig, fit_thumb_coefficients, thumb_fit_data


class CalibrationCollector:
    """Runs the guided routine (``teleop.calibration.ROUTINE``) on EXO_JOINT_STATES of a
    bus: ``start()``, then ``done()`` once the routine's time has passed, then
    ``result(operator)`` → ``(Calibration, MappingConfig)`` with the thumb mapping fitted."""

    def __init__(self, bus, clock: Clock, config: CalibrationConfig | None = None) -> None:
        self.clock = clock
        self.recorder = CalibrationRecorder(config)
        self.guide = GuidedCalibration(self.recorder)
        self.samples = 0
        #: Samples that could not be used (undecodable, wrong size, NaN), per topic.
        self.rejects = codec.RejectCounter(logging.getLogger("teleop.calibration.collector"))
        self._started = False
        self._sub = bus.subscribe(topics.EXO_JOINT_STATES, self._on_message)

    def start(self) -> None:
        self.guide.start(self.clock.now_s())
        self._started = True

    @property
    def duration_s(self) -> float:
        return sum(s.duration_s for s in self.recorder.routine)

    def _on_message(self, key: str, payload: bytes) -> None:
        if not self._started:
            return
        try:  # a bad sample is counted and logged; it does not stop the routine
            js = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, payload))
            if js.position.shape != (uhex.N_JOINTS,):
                raise CalibrationError(f"{key}: expected {uhex.N_JOINTS} positions, got {js.position.size}")
            self.guide.update(self.clock.now_s(), js.position)
        except (codec.CodecError, CalibrationError) as exc:
            self.rejects.reject(key, str(exc))
            return
        self.samples += 1

    def done(self) -> bool:
        return self._started and self.guide.done(self.clock.now_s())

    def result(self, operator: str):
        self._sub.close()
        calibration = self.recorder.calibration(operator)
        q, y, w = thumb_fit_data(self.recorder, calibration)
        fit = fit_thumb_coefficients(q, y, calibration, weights=w)
        return calibration, fit.apply_to(MappingConfig())


def save_calibration(path: Path, calibration, mapping_config) -> Path:
    """One per-operator TOML: the ``[calibration]`` ranges and the fitted ``[mapping]``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(calibration.to_toml() + "\n" + mapping_config.to_toml())
    return path


def load_calibration(path: Path):
    """``(Calibration, MappingConfig)`` from a file written by ``save_calibration`` (a file
    without a ``[mapping]`` table gets the default mapping)."""
    return Calibration.load(path), MappingConfig.from_toml(path)

