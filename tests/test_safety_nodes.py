"""E-stop acceptance in a lockstep session (sim exo + virtual operator, MuJoCo SVH, teleop
node, 1 ms cycles): from the topic and from the operator's key, the exo torques are zero and
the hand's target is frozen at its position within one cycle, nothing moves until a reset,
and every safety action is a session event."""

from __future__ import annotations

import numpy as np
import pytest

from exograsp.lockstep import LockstepSession as lockstep_session
from exograsp.spec_io import load_spec
from recordings.keys import KeyEvents
from teleop.bus import codec, topics


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("calibration")
    with lockstep_session(_spec(d, 0.2)) as s:
        s.run()
    return d


def _spec(calibration_dir, duration_s: float):
    return load_spec(values={"operator.calibration_dir": str(calibration_dir), "scenario.object.name": "sphere",
                             "session.duration_s": duration_s})


def _stop_and_check(s, press, release):
    """Grasp for 1.5 s, ``press()``, one 1 ms cycle, then 0.3 s stopped, ``release()``, 0.5 s."""
    s.run(1.5)
    assert np.any(np.abs(s.exo.last_torque_nm) > 1e-3)  # the feedback was on: the stop has work to do
    press()
    s.run(0.001)  # one low-level cycle
    assert s.exo.last_torque_nm.tolist() == [0.0] * 5
    held_at = s.hand.last_state.channel_position_rad.copy()  # read at the start of that cycle
    np.testing.assert_allclose(s.hand.last_target_rad, held_at, atol=1e-12)  # frozen where the hand was
    applied = s.hand.counters()["commands_applied"]
    targets, torques = [], []
    s.run(0.3, on_cycle=lambda k: (targets.append(s.hand.last_target_rad.copy()),
                                   torques.append(s.exo.last_torque_nm.copy())))
    assert np.all(np.asarray(torques) == 0.0)  # zero on every cycle
    assert np.all(np.asarray(targets) == held_at)  # the target never moved ...
    assert s.hand.counters()["commands_applied"] == applied  # ... though teleop kept commanding
    assert np.max(np.abs(s.hand.last_state.channel_position_rad - held_at)) < 0.02  # and the hand holds
    assert s.hand.counters()["estop_latched"] == 1 and s.exo.counters()["estop_latched"] == 1
    release()
    s.run(0.5)
    assert s.hand.counters()["commands_applied"] > applied and s.hand.counters()["estop_latched"] == 0
    kinds = [(e.get("device"), e.get("action")) for e in s.events if e.get("kind") == "safety"]
    assert kinds.count(("hand", "estop")) == 1 and kinds.count(("exo", "estop")) == 1
    assert kinds.count(("hand", "reset")) == 1 and kinds.count(("exo", "reset")) == 1
    return s.events


def test_estop_from_the_topic_freezes_the_hand_and_zeroes_the_exo_within_one_cycle(calibration_dir):
    with lockstep_session(_spec(calibration_dir, 3.0)) as s:
        pub = s.bus.publisher(topics.ESTOP)
        events = _stop_and_check(
            s, lambda: pub.put(codec.json_payload({"action": "stop", "source": "test", "reason": "button"})),
            lambda: pub.put(codec.json_payload({"action": "reset", "source": "test"})))
    stop = next(e for e in events if e.get("action") == "estop")
    assert stop["source"] == "test" and stop["reason"] == "button"


def test_estop_from_the_key(calibration_dir):
    with lockstep_session(_spec(calibration_dir, 3.0)) as s:
        keys = KeyEvents(s.bus, s.clock)
        events = _stop_and_check(s, lambda: keys.handle_key("x"), lambda: keys.handle_key("z"))
    assert [e["kind"] for e in events if e["kind"] in ("estop", "estop_reset")] == ["estop", "estop_reset"]


def test_a_malformed_estop_message_is_rejected_and_nothing_stops(calibration_dir):
    with lockstep_session(_spec(calibration_dir, 0.3)) as s:
        s.run(0.2)
        s.bus.publisher(topics.ESTOP).put(codec.json_payload({"action": "halt"}))
        s.bus.publisher(topics.ESTOP).put(b"\x00garbage")
        s.run(0.01)
        assert s.hand.counters()["safety_rejected"] == 2 and s.exo.counters()["safety_rejected"] == 2
        assert s.hand.counters()["estop_latched"] == 0
