"""The closed teleoperation loop in lockstep: SimExo + virtual operator, MuJoCo SVH, the
teleop node and the passivity port, on one SimClock and LocalBus (``exograsp.lockstep``)."""

from __future__ import annotations

import json
import numpy as np
import pytest

from hardware import svh, uhex
from teleop.bus import codec, topics
from teleop.calibration import Calibration
from teleop.runner import run_lockstep
from exograsp.operator_calibration import load_calibration

from exograsp.lockstep import LockstepSession as lockstep_session
from exograsp.spec import SpecError
from exograsp.spec_io import load_spec

FLEX = [i for i, n in enumerate(uhex.JOINT_NAMES) if n.endswith("Flexion") and not n.startswith("Thumb_CMC")]
GRASP_S = 3.5


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory):
    """One calibration routine for the whole module (the first session performs it)."""
    d = tmp_path_factory.mktemp("calibration")
    config = load_spec(values={"operator.calibration_dir": str(d), "session.duration_s": 0.2})
    with lockstep_session(config) as s:
        assert s.calibrated_now
        s.run()
    return d


#: The old SessionConfig keyword → its spec key.
_KEYS = {"duration_s": "session.duration_s", "seed": "session.seed", "object_name": "scenario.object.name",
         "passivity": "teleop.passivity.enabled"}


def _session(calibration_dir, **kw):
    # The envelopes below (oscillation per teleop cycle, port energies) were measured with the
    # teleop node at 100 Hz; the 1 kHz default is covered by tests/test_teleop_hot_path.py.
    teleop = {"rate_hz": 100.0, **kw.pop("teleop", {})}
    kw.setdefault("duration_s", GRASP_S)
    values = {"operator.calibration_dir": str(calibration_dir), **{_KEYS[k]: v for k, v in kw.items()},
              **{f"teleop.{k}": v for k, v in teleop.items()}}
    return load_spec(values=values)


_RUNS: dict = {}


def _run(calibration_dir, **kw):
    key = json.dumps(kw, sort_keys=True)
    if key not in _RUNS:
        c = _session(calibration_dir, **kw)
        with lockstep_session(c) as s:
            _RUNS[key] = s.run()
    return _RUNS[key]


def test_calibration_is_stored_and_used(calibration_dir):
    path = calibration_dir / "virtual.toml"
    calibration, mapping_config = load_calibration(path)
    assert isinstance(calibration, Calibration) and calibration.operator == "virtual"
    assert np.all(calibration.span_rad >= calibration.min_range_rad)
    # the thumb combination was fitted, not the default one
    assert mapping_config.thumb_coefficients != type(mapping_config)().thumb_coefficients
    c = _session(calibration_dir, duration_s=0.1)
    with lockstep_session(c) as s:
        assert not s.calibrated_now
        np.testing.assert_array_equal(s.teleop.laws.mapping.calibration.q_min_rad, calibration.q_min_rad)
        np.testing.assert_array_equal(s.teleop.laws.mapping.calibration.q_max_rad, calibration.q_max_rad)


def _window(trace, t0_s=3.0, t1_s=3.3):
    """Samples of the grasp's first hold: the close phase (rest 0.3 s, approach 1 s, close
    1.5 s) is over, the operator holds or still squeezes."""
    return (trace["t_s"] >= t0_s) & (trace["t_s"] <= t1_s)


@pytest.mark.parametrize("object_name", ["glass", "sphere"])
def test_grasp_with_feedback_stops_the_operator_earlier(calibration_dir, object_name):
    on = _run(calibration_dir, object_name=object_name)
    off = _run(calibration_dir, object_name=object_name, teleop={"feedback": False})
    t_on, t_off = on.trace, off.trace
    w = _window(t_on)
    # the SVH closed on the object: fingers flexed, contact currents well above friction on several channels
    assert np.mean(t_on["hand_q_rad"][w].mean(axis=0)[:8] / svh.CHANNEL_UPPER_RAD[:8]) > 0.4
    current = np.abs(t_on["hand_current_a"][w]).mean(axis=0)
    assert (current / svh.CURRENT_LIMIT_A > 0.5).sum() >= 4, current
    assert np.abs(t_on["hand_current_a"][t_on["t_s"] < 0.9]).mean() < 0.5 * current.mean()  # they rose
    # the feedback reached the operator: the actuators resist the closing ...
    assert t_on["tau_applied_nm"][w].min() < -0.02
    assert np.abs(t_off["tau_applied_nm"]).max() == 0.0
    # ... and the operator's fingers stopped earlier (less flexion) than without it
    flex_on = t_on["q14_rad"][w][:, FLEX].sum(axis=1).mean()
    flex_off = t_off["q14_rad"][w][:, FLEX].sum(axis=1).mean()
    assert flex_on < flex_off - 0.2, (flex_on, flex_off)


def test_lockstep_is_deterministic_for_a_seed(calibration_dir):
    results = []
    for seed in (7, 7, 8):
        c = _session(calibration_dir, object_name="sphere", seed=seed, duration_s=1.5)
        with lockstep_session(c) as s:
            results.append(s.run().trace)
    for key in ("q14_rad", "hand_q_rad", "hand_current_a", "tau_applied_nm", "energy_j"):
        np.testing.assert_array_equal(results[0][key], results[1][key])
    assert np.abs(results[0]["q14_rad"] - results[2]["q14_rad"]).max() > 1e-3  # another seed, another operator


#: A stiff contact (the glass, grasped hard) with 3x the reflection gains and 30 ms delay.
UNSTABLE = {"feedback_gain": 3.0, "feedback_delay_s": 0.03}


def _oscillation(trace) -> float:
    """RMS of the applied actuator torque's step-to-step change over the grasp's second half [N m]."""
    tau = trace["tau_applied_nm"]
    return float(np.sqrt(np.mean(np.diff(tau[len(tau) // 2:], axis=0) ** 2)))


def test_passivity_damps_a_stiff_delayed_contact(calibration_dir):
    free = _run(calibration_dir, object_name="glass", passivity=False, teleop=UNSTABLE, duration_s=5.0)
    damped = _run(calibration_dir, object_name="glass", passivity=True, teleop=UNSTABLE, duration_s=5.0)
    # without the controller the delayed, high-gain loop oscillates and the ports deliver energy
    assert free.min_port_energy_j.min() < -0.1, free.min_port_energy_j
    assert _oscillation(free.trace) > 0.01
    # with it the oscillation is a third or less and the worst port's deficit a fifth or less
    assert _oscillation(damped.trace) < _oscillation(free.trace) / 3
    assert damped.min_port_energy_j.min() > free.min_port_energy_j.min() / 5
    # at 0.75x the reflection gains, without delay, every port stays above -1 mJ
    normal = _run(calibration_dir, object_name="glass", passivity=True, teleop={"feedback_gain": 0.75},
                  duration_s=5.0)
    assert normal.min_port_energy_j.min() >= -1e-3, normal.min_port_energy_j


def test_passivity_keeps_every_port_above_minus_1mj_at_3x_gain_and_30ms_delay(calibration_dir):
    """The capped damper alone leaves about -0.1 J here; force reduction (the default) stops
    the ports from delivering the rest."""
    damped = _run(calibration_dir, object_name="glass", passivity=True, teleop=UNSTABLE, duration_s=5.0)
    assert damped.min_port_energy_j.min() >= -1e-3, damped.min_port_energy_j
    free = _run(calibration_dir, object_name="glass", passivity=False, teleop=UNSTABLE, duration_s=5.0)
    assert _oscillation(damped.trace) < _oscillation(free.trace) / 3


def test_watchdog_holds_the_hand_and_zeroes_the_feedback(calibration_dir):
    c = _session(calibration_dir, object_name="sphere", duration_s=3.0)
    with lockstep_session(c) as s:
        s.run()
        commands, motor = [], []
        s.bus.subscribe(topics.HAND_COMMANDS, lambda k, p: commands.append(
            codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, p)).position))
        s.bus.subscribe(topics.EXO_MOTOR_COMMANDS, lambda k, p: motor.append(
            codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, p)).effort))
        held = s.teleop.last_safe_target_rad.copy()
        assert np.abs(s.teleop.tau_actuator_nm).max() > 0  # feedback was on before the fault
        # the exo node dies: only hand and teleop keep running
        t_dead = s.clock.now_s()
        run_lockstep([s.hand, s.teleop], s.clock, 0.3)
        timeout_s = c.teleop.exo_timeout_s
        n_grace = int(np.ceil(timeout_s * c.teleop.rate_hz)) + 1
        after = np.array(commands[n_grace:])
        np.testing.assert_allclose(after, np.broadcast_to(after[0], after.shape))
        assert np.abs(after[0] - held).max() < 0.05
        assert np.all(np.array(motor[n_grace:]) == 0.0)
        stale = [e for e in s.events if e.get("kind") == "watchdog" and e.get("expired")]
        assert stale and stale[0]["stream"] == topics.EXO_JOINT_STATES
        assert t_dead < stale[0]["stamp_s"] <= t_dead + timeout_s + 2 / c.teleop.rate_hz
        assert s.teleop.status["watchdogs"]["exo"]["expired"] is True
        assert s.teleop.status["hand_command"] == "held" and s.teleop.status["feedback"] == "zeroed"


def test_bad_messages_and_configs_are_rejected_clearly():
    from hardware.clock import SimClock
    from teleop.bus import LocalBus
    from teleop.errors import TeleopError
    from teleop.nodes import JointStatePublisher
    from teleop.teleop_node import TeleopNode, TeleopNodeConfig

    with pytest.raises(TeleopError, match="rate_hz"):
        TeleopNodeConfig(rate_hz=2000.0)
    with pytest.raises(SpecError, match=r"session.duraton_s: unknown key; valid keys of \[session\]: duration_s"):
        load_spec(values={"session.duraton_s": 3})
    clock, bus = SimClock(), LocalBus()
    node = TeleopNode(bus, clock)
    exo = bus.publisher(topics.EXO_JOINT_STATES)
    exo.put(b"\x00\x01garbage")
    JointStatePublisher(bus, topics.EXO_JOINT_STATES, uhex.JOINT_FULL_NAMES[:5]).put(0.0, np.zeros(5))
    JointStatePublisher(bus, topics.EXO_JOINT_STATES, uhex.JOINT_FULL_NAMES).put(0.0, np.full(14, np.nan))
    node.step()
    assert node.exo.rejects.total == 3 and node.exo.latest is None
    assert node.status["rejected"] == 3 and node.status["hand_command"] == "waiting"
    # a valid operator sample without hand states: no command is invented, feedback stays zero
    JointStatePublisher(bus, topics.EXO_JOINT_STATES, uhex.JOINT_FULL_NAMES).put(0.0, np.zeros(14))
    clock.advance_s(0.01)
    node.step()
    assert node.last_safe_target_rad is None and np.all(node.tau_actuator_nm == 0.0)
