"""A session spec with every field changed from its default (for the spec tests)."""

from __future__ import annotations

from exograsp.spec_io import load_spec, spec_to_dict

#: Keys left at their defaults, and why: the session gives every child its own bus
#: endpoints; the sim driver's program is ``scenario.program``; the file options need files;
#: the real drivers need devices (their options are checked in the driver tests); a secured
#: bus needs the files of ``exograsp secure init`` (tests/test_secure.py).
UNCHANGED = {
    "hand.driver", "exo.driver", "bus.secure", "bus.identity",
    "bus.connect", "bus.listen", "bus.mode", "bus.multicast_scouting",
    "exo.options.program", "exo.options.kinematics_toml", "exo.options.operator_toml",
}

#: Values that must keep a relation (rates that divide each other, unit quaternions, ...).
SPECIAL = {
    "session.duration_s": 2.0, "session.seed": 4,
    "bus.rendezvous": "",
    "recorder.enabled": False,
    "operator.id": "op2",
    "scenario.program": "taxonomy", "scenario.object.name": "sphere", "scenario.object.mesh_collision": "decompose",
    "scenario.object.offset_m": [0.01, 0.0, 0.0],
    "hand.rate_hz": 500.0, "hand.publish_hz": 100.0,
    "exo.rate_hz": 500.0, "exo.publish_hz": 250.0,
    "hand.options.physics_dt_s": 0.0005, "exo.options.physics_dt_s": 0.0005,
    "exo.options.actuator_limit_nm": [0.35] * 5,
    "hand.options.scene.object_xy_m": [0.005, -0.005], "hand.options.scene.wrist_quat_wxyz": [0.0, 1.0, 0.0, 0.0],
    "hand.options.scene.weld_solimp": [0.9, 0.99, 0.001, 0.5, 2.0],
    "teleop.rate_hz": 50.0, "teleop.status_rate_hz": 5.0, "teleop.feedback_delay_s": 0.02,
    "teleop.passivity.publish_hz": 50.0,
    "hand.limits.target_slew_rad_s": 40.0,
    "exo.limits.position_min_rad": [-3.0] * 5, "exo.limits.position_max_rad": [3.0] * 5,
    "teleop.passivity.torque_limit_nm": 0.35, "teleop.nullspace.actuator_limit_nm": [0.35] * 5,
    "teleop.force_reflection.sign": [-1.0] + [1.0] * 8,
    "teleop.mapping.ring_weights": [0.6, 0.4], "teleop.mapping.little_weights": [0.4, 0.6],
    "teleop.calibration.lower_percentile": 2.0, "teleop.calibration.upper_percentile": 98.0,
    "process.low_level_cpus": [1, 0], "process.low_level_nice": -9,
    "process.teleop_in": "own",
}


def _changed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 1.25 if value else 0.01
    if isinstance(value, list):
        return [_changed(v) for v in value] if value else [0.01]
    raise AssertionError(f"no rule to change {value!r}")


def leaves(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        out.update(leaves(v, key) if isinstance(v, dict) else {key: v})
    return out


def every_field_changed(calibration_dir: str):
    """The spec, with ``operator.calibration_dir`` = ``calibration_dir``."""
    values = {}
    for key, value in leaves(spec_to_dict(load_spec())).items():
        if key in UNCHANGED:
            continue
        values[key] = SPECIAL.get(key, value if isinstance(value, str) else None)
        if values[key] is None:
            values[key] = _changed(value)
    values["operator.calibration_dir"] = calibration_dir
    return load_spec(values=values)
