"""The session spec: one loader that names bad keys, one --set syntax, a TOML that reads
back equal, and one builder whose nodes hold exactly the spec's settings."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from exograsp.build import build_nodes
from exograsp.cli import main
from exograsp.paths import calibration_path
from exograsp.session import prepare, session_metadata
from exograsp.spec import NODE_NAMES, SessionSpec, SpecError
from exograsp.spec_io import load_spec, parse_set, spec_to_dict, spec_to_toml
from hardware.clock import SimClock
from sim_backend.postures.loader import load_program
from teleop.bus import LocalBus
from teleop.calibration import Calibration
from teleop.mapping import MappingConfig
from exograsp.operator_calibration import save_calibration

from tests.spec_fixtures import UNCHANGED, every_field_changed, leaves


def test_the_effective_spec_reads_back_equal_and_fills_the_simulations_choices(tmp_path):
    spec = load_spec(values={"scenario.object.name": "sphere"})
    path = tmp_path / "s.toml"
    path.write_text(spec_to_toml(spec))
    assert load_spec(path) == spec
    assert spec.scenario.program == "power_sphere"
    caps = spec.teleop.passivity.port_mass_nm_s_rad
    assert len(caps) == 5 and 0.02 < min(caps) < max(caps) < 0.05  # the sim operator's caps, not 0.01
    assert load_spec(values={"teleop.passivity.port_mass_nm_s_rad": 0.02}).teleop.passivity.port_mass_nm_s_rad == 0.02


def test_every_field_of_a_changed_spec_reads_back_and_differs_from_the_default(tmp_path):
    spec = every_field_changed(str(tmp_path))
    default, changed = leaves(spec_to_dict(load_spec())), leaves(spec_to_dict(spec))
    same = [k for k in default if default[k] == changed[k] and k not in UNCHANGED]
    assert not same and set(default) == set(changed)
    path = tmp_path / "changed.toml"
    path.write_text(spec_to_toml(spec))
    assert load_spec(path) == spec


@pytest.mark.parametrize("item, message", [
    ("teleop.rat_hz=3", "teleop.rat_hz: unknown key; valid keys of [teleop]: rate_hz, exo_timeout_s"),
    ("teleop.rate_hz=\"fast\"", "teleop.rate_hz: expected a number, got 'fast' (str)"),
    ("teleop.rate_hz=nan", "teleop.rate_hz: expected a finite number, got nan"),
    ("teleop.exo_timeout_s=-0.1", "teleop.exo_timeout_s: expected a value > 0, got -0.1"),
    ("teleop.feedback_delay_s=-1", "teleop.feedback_delay_s: expected a time >= 0 s, got -1.0"),
    ("teleop.feedback=1", "teleop.feedback: expected true or false, got 1 (int)"),
    ("teleop.force_reflection.gain=[0.3, 0.3]", "teleop.force_reflection: ForceReflectionConfig.gain"),
    ("teleop.mapping.thumb_offset=[0.0, 0.0, 0.0]", "teleop.mapping.thumb_offset: expected an array of 2 values"),
    ("session.seed=1.5", "session.seed: expected an integer, got 1.5"),
    ("teleop.rate_hz.x=1", "teleop.rate_hz: expected a number, got {'x': 1} (dict)"),
    ("scenario.object.name=teapot", "scenario.object.name: unknown object 'teapot'"),
    ("hand.driver=svh", "hand.driver: no hand driver named 'svh'; valid names: sim"),
    ("hand.options.port=\"/dev/ttyUSB0\"", "hand.options.port: unknown key; valid keys of [hand.options]"),
    ("=3", "--set expects KEY=VALUE"),
])
def test_a_bad_spec_names_the_key(item, message):
    with pytest.raises(SpecError) as info:
        load_spec(sets=[item])
    assert message in str(info.value), str(info.value)


@pytest.mark.parametrize("item, key", [("teleop.rat_hz=3", "teleop.rat_hz"), ("teleop.rate_hz=\"x\"", "teleop.rate_hz"),
                                       ("teleop.rate_hz=nan", "teleop.rate_hz"),
                                       ("teleop.hand_timeout_s=-1", "teleop.hand_timeout_s")])
@pytest.mark.parametrize("mode", [[], ["--lockstep"]])
def test_a_bad_spec_fails_before_any_process_starts(tmp_path, capsys, item, key, mode):
    out = tmp_path / "out"
    assert main(["session", "--sim", *mode, "--out", str(out), "--set", item]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"error: {key}: ") and len(err.strip().splitlines()) == 1, err
    assert not out.exists()  # no spec, no logs, no calibration, no recording: nothing started


def test_set_values_are_toml_and_bare_words_are_text():
    assert parse_set("teleop.force_reflection.gain=[0.0, 0.3, 0.3, 0.3, 0.3]") == (
        "teleop.force_reflection.gain", [0.0, 0.3, 0.3, 0.3, 0.3])
    assert parse_set("scenario.object.name=sphere") == ("scenario.object.name", "sphere")
    assert parse_set("teleop.feedback=false") == ("teleop.feedback", False)
    with pytest.raises(SpecError, match="not a TOML value"):
        parse_set("operator.id=two words")


def test_the_operators_thumb_fit_replaces_only_the_mapping_defaults(tmp_path):
    fitted = MappingConfig(thumb_coefficients=((0.1, 0.0, 0.5, 0.0, 0.4), (0.5, 0.5, 0.0, 0.0, 0.0)),
                           thumb_offset=(0.05, 0.0))
    spec = load_spec(values={"operator.calibration_dir": str(tmp_path)})
    save_calibration(calibration_path(spec), Calibration.nominal("virtual"), fitted)
    effective, calibration, calibrated_now = prepare(spec)
    assert not calibrated_now and effective.teleop.mapping.thumb_coefficients == fitted.thumb_coefficients
    assert effective.teleop.mapping.thumb_offset == (0.05, 0.0)
    given = load_spec(values={"operator.calibration_dir": str(tmp_path), "teleop.mapping.thumb_offset": [0.1, 0.1]})
    assert prepare(given)[0].teleop.mapping.thumb_offset == (0.1, 0.1)  # the spec's own value is kept


def test_the_builder_gives_every_law_the_specs_config(tmp_path):
    """Lockstep's nodes hold the spec's values: a do-nothing builder (defaults) fails each."""
    spec = every_field_changed(str(tmp_path))
    calibration = Calibration.nominal("op2")
    built = build_nodes(spec, LocalBus(), SimClock(), calibration=calibration)
    try:
        assert list(built.nodes) == list(NODE_NAMES)
        c = json.loads(json.dumps(built.configs()))
        t = spec.teleop
        assert c["teleop"]["node"]["rate_hz"] == 50.0 and c["teleop"]["node"]["feedback_ramp_s"] == t.feedback_ramp_s
        assert c["teleop"]["force_reflection"]["gain"] == pytest.approx([g * t.feedback_gain for g in t.force_reflection.gain])
        assert c["teleop"]["force_reflection"]["sign"] == list(t.force_reflection.sign)
        assert c["teleop"]["mapping"]["filter"] == spec_to_dict(t.mapping.filter)
        assert c["teleop"]["nullspace"] == spec_to_dict(t.nullspace)
        assert c["exo"]["passivity"] == spec_to_dict(t.passivity.law_config())
        assert c["exo"]["passivity_publish_every"] == 10  # 500 Hz / 50 Hz
        assert c["exo"]["node"] == {"rate_hz": 500.0, "publish_hz": 250.0, "command_timeout_s": spec.exo.command_timeout_s}
        assert c["exo"]["options"]["joint_encoder_noise_rad"] == spec.exo.options.joint_encoder_noise_rad
        assert c["exo"]["operator"] == {"program": "taxonomy", "seed": load_program("taxonomy").seed + 4}
        assert c["hand"]["options"]["kp_a_per_rad"] == list(spec.hand.options.kp_a_per_rad)
        assert c["hand"]["options"]["scene"]["table_top_z_m"] == spec.hand.options.scene.table_top_z_m
        assert c["hand"]["object"]["radius_m"] == spec.scenario.object.radius_m
        assert c["hand"]["node"]["publish_poses"] is False
    finally:
        built.close()


def test_a_thumb_gain_of_zero_reaches_the_law():
    spec = load_spec(sets=["teleop.force_reflection.gain=[0.0, 0.3, 0.3, 0.3, 0.3]"])
    built = build_nodes(spec, LocalBus(), SimClock(), only=("teleop",), calibration=Calibration.nominal())
    reflection = built.nodes["teleop"].laws.reflection
    tau14 = reflection.operator_torques(np.full(9, 0.5))  # every channel loaded
    assert np.all(tau14[:5] == 0.0) and np.abs(tau14[5:]).max() > 0.0
    assert list(built.nodes) == ["teleop"]


def test_the_recordings_metadata_holds_the_whole_spec_and_the_objects_parameters():
    spec = load_spec(values={"scenario.object.name": "glass", "scenario.object.height_m": 0.1})
    meta = session_metadata(spec, Calibration.nominal())
    assert load_spec(data=tomllib.loads(meta["exograsp.spec"]["toml"])) == spec
    assert meta["object"] == {"name": "glass", "height_m": 0.1, "top_diameter_m": 0.075, "bottom_diameter_m": 0.06,
                              "wall_m": 0.004, "friction": 1.0}


def test_spec_defaults_are_the_components_defaults():
    from teleop.nodes import HandNodeConfig
    from teleop.teleop_node import TeleopNodeConfig

    spec = SessionSpec()
    assert spec.teleop.rate_hz == TeleopNodeConfig().rate_hz and spec.hand.rate_hz == HandNodeConfig().rate_hz
