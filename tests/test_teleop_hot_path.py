"""The teleop node's hot path: preallocated JointState encoding equals rosbags' bytes, the
monitoring topics are decimated, and the optimised cycle gives the outputs the node gave
before its optimisation on a recorded input sequence (tests/teleop_reference.py)."""

from __future__ import annotations

import numpy as np
import pytest

from hardware import svh, uhex
from hardware.clock import SimClock
from teleop.bus import LocalBus, codec, topics
from teleop.errors import CodecError, TeleopConfigError
from teleop.nodes.node import JointStatePublisher
from teleop.teleop_node import TeleopNode, TeleopNodeConfig
from tests import teleop_reference as ref


def _rosbags(names, stamp_s, **fields):
    return codec.encode(codec.JOINT_STATE, codec.joint_state(names, stamp_s=stamp_s, **fields))


@pytest.mark.parametrize("fields", [("position",), ("effort",), ("position", "effort"),
                                    ("position", "velocity", "effort"), ("velocity",)])
@pytest.mark.parametrize("names", [svh.CHANNEL_FULL_NAMES, uhex.JOINT_FULL_NAMES, uhex.ACTUATOR_FULL_NAMES,
                                   ("a", "bb", "ccc", "dddd", "ünï")])
def test_encoder_bytes_equal_rosbags(names, fields):
    rng = np.random.default_rng(len(names) + len(fields))
    enc = codec.JointStateEncoder(names, fields)
    for stamp_s in (0.0, 1.5, 1234.000000001, 7.9999999999, float(rng.uniform(0, 1e6))):
        values = {f: rng.normal(size=len(names)) * 10.0 ** rng.integers(-9, 9) for f in fields}
        values[fields[0]][0] = -0.0
        got = enc.encode(stamp_s, **values)
        assert got == _rosbags(names, stamp_s, **values)
        back = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, got))
        for f in fields:
            np.testing.assert_array_equal(getattr(back, f), values[f])


def test_encoder_refuses_wrong_values():
    enc = codec.JointStateEncoder(svh.CHANNEL_FULL_NAMES, ("position",))
    with pytest.raises(CodecError, match="expected 9 values"):
        enc.encode(1.0, position=np.zeros(8))
    with pytest.raises(CodecError, match="expected 9 values"):
        enc.encode(1.0, position=None)
    with pytest.raises(CodecError, match="stamp_s"):
        enc.encode(-1.0, position=np.zeros(9))
    with pytest.raises(CodecError, match="unknown fields"):
        codec.JointStateEncoder(("a",), ("torque",))
    # a list is fine, and the encoder keeps no reference to the caller's array
    v = np.arange(9.0)
    first = enc.encode(2.0, position=v)
    v[:] = -1.0
    assert first == _rosbags(svh.CHANNEL_FULL_NAMES, 2.0, position=np.arange(9.0))
    assert enc.encode(2.0, position=list(range(9))) == first


def test_publisher_encodes_each_field_combination_like_rosbags():
    bus, got = LocalBus(), []
    bus.subscribe(topics.RENDERING, lambda k, p: got.append(p))
    pub = JointStatePublisher(bus, topics.RENDERING, uhex.ACTUATOR_FULL_NAMES)
    a, b = np.linspace(-1, 1, 5), np.linspace(2, 3, 5)
    pub.put(0.5, position=a, effort=b)
    pub.put(0.75, effort=b)
    pub.put(1.0, position=a, effort=b)
    names = uhex.ACTUATOR_FULL_NAMES
    assert got == [_rosbags(names, 0.5, position=a, effort=b), _rosbags(names, 0.75, effort=b),
                   _rosbags(names, 1.0, position=a, effort=b)]
    with pytest.raises(CodecError, match="expected 5 values"):
        pub.put(1.0, effort=np.zeros(4))


def test_monitoring_topics_are_decimated():
    got, node = ref.replay(ref.make_node, ref.scenario_inputs(), 1000)
    counts = {k: len(v["cycle"]) for k, v in got.items()}
    assert counts[topics.HAND_COMMANDS] == counts[topics.EXO_MOTOR_COMMANDS] == 1000
    assert counts[topics.FEEDBACK] == counts[topics.RENDERING] == 100
    assert list(got[topics.FEEDBACK]["cycle"]) == list(range(0, 1000, 10))
    assert node.config.monitor_every == 10
    assert TeleopNodeConfig(rate_hz=100.0).monitor_every == 1
    assert TeleopNodeConfig(rate_hz=50.0).monitor_every == 1
    assert TeleopNodeConfig(rate_hz=500.0, monitor_hz=50.0).monitor_every == 10
    with pytest.raises(TeleopConfigError, match="monitor_hz"):
        TeleopNodeConfig(rate_hz=1000.0, monitor_hz=300.0)


def test_optimised_cycle_gives_the_reference_outputs():
    """Equal (to the last bit, up to BLAS rounding) to the node before its optimisation on the same inputs
    (start-up, feedback fade-in, an 80 ms exo gap: watchdog, hold, zero feedback, recovery)."""
    want = dict(np.load(ref.DATA / "teleop_reference.npz"))
    got = ref.outputs(_never_waits)
    for key, value in want.items():
        # to the last bit in a fresh process; BLAS may round the last bit differently once other
        # work has set its thread count (seen in the full suite): 1e-13 relative still fails any change
        np.testing.assert_allclose(got[key], value, rtol=1e-13, atol=1e-18, err_msg=key)
    tau = want["tau_actuator_nm"]
    assert np.abs(tau).max() > 0.05  # the sequence has contact forces ...
    zero = np.flatnonzero(np.abs(tau).sum(axis=1) == 0)
    # ... zero at the first cycle (fade-in 0) and while the exo stream is stale: from the
    # 50 ms timeout after the last sample before the gap to the first sample after it (5 ms later)
    assert zero[0] == 0 and zero.size >= 30
    assert np.all((zero[1:] >= 1000 * (ref.GAP_S[0] + 0.05) - 1) & (zero[1:] <= 1000 * ref.GAP_S[1] + 6))


def _never_waits(bus, clock):
    return ref.make_node(bus, clock, force_wait_s=0.0)


def test_at_1_khz_the_force_path_waits_a_cycle_off_the_cycle_that_maps_an_exo_sample():
    """With the default ``force_wait_s`` a 1 kHz node never maps a new exo sample and runs the
    force path in one cycle (but the first after a (re)start, when it has no torques to keep): the torques of such a cycle are the previous cycle's and the
    next cycle has the ones the node without waiting had (a lag of one cycle, nothing else);
    the hand targets are untouched. At 100 Hz nothing waits (a cycle there is 10 ms)."""
    want = ref.outputs(_never_waits)
    ran: dict[str, list[int]] = {"map": [], "force": []}

    def spied(bus, clock):
        node = ref.make_node(bus, clock)
        reflect, mapping = node._reflect, node.laws.mapping.map
        node._reflect = lambda *a: (ran["force"].append(node.cycles), reflect(*a))[1]
        node.laws.mapping.map = lambda *a: (ran["map"].append(node.cycles), mapping(*a))[1]
        return node

    got = ref.outputs(spied)
    np.testing.assert_array_equal(got["hand_target_rad"], want["hand_target_rad"])
    both = sorted(set(ran["map"]) & set(ran["force"]))  # only at (re)start: nothing to keep for a cycle
    assert ran["map"] and ran["force"] and len(both) == 2 and both[0] == 1
    assert 1000 * ref.GAP_S[1] < both[1] < 1000 * ref.GAP_S[1] + 10, both
    tau, tau0 = got["tau_actuator_nm"], want["tau_actuator_nm"]
    same = np.all(tau == tau0, axis=1)
    lagged = np.r_[False, np.all(tau[1:] == tau0[:-1], axis=1)]
    assert np.all(same | lagged)
    waited = np.flatnonzero(~same)  # cycles whose torques differ: each one right after an exo sample ...
    mapped = np.asarray(ran["map"]) - 1  # (node.cycles counts from 1)
    assert 50 < waited.size <= len(mapped) and np.isin(waited, mapped).all()
    assert np.all(same[waited + 1])  # ... and the next cycle has them
    assert not TeleopNode(LocalBus(), SimClock(), TeleopNodeConfig(rate_hz=100.0))._waits


def _both(payload: bytes):
    out = []
    for decode in (codec.decode_joint_state, lambda d: codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, d))):
        try:
            out.append(decode(payload))
        except CodecError:
            out.append(None)
    return out


def test_fast_decoder_equals_rosbags_on_valid_and_mutated_payloads():
    import random

    rng, nrng = random.Random(0), np.random.default_rng(0)
    payloads = [
        _rosbags(svh.CHANNEL_FULL_NAMES, 3.25, position=nrng.normal(size=9), velocity=nrng.normal(size=9),
                 effort=nrng.normal(size=9)),
        _rosbags(uhex.JOINT_FULL_NAMES, 0.0, position=nrng.normal(size=14)),
        _rosbags((), 1.0, position=nrng.normal(size=3)),  # nameless command
        _rosbags(("ä", "b"), 2.0, effort=[1.0, 2.0]),
    ]
    n_ok = n_err = 0
    for base in payloads:
        for i in range(400):
            x = bytearray(base)
            if i:
                kind = rng.randrange(3)
                if kind == 0:
                    x = x[:rng.randrange(len(x))]
                elif kind == 1:
                    x += bytes(rng.randrange(1, 9))
                else:
                    for _ in range(rng.randrange(1, 4)):
                        x[rng.randrange(4, len(x))] = rng.randrange(256)
            fast, slow = _both(bytes(x))
            assert (fast is None) == (slow is None), bytes(x).hex()
            if fast is None:
                n_err += 1
                continue
            n_ok += 1
            assert fast.names == slow.names and fast.stamp_s == slow.stamp_s
            for f in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(fast, f), getattr(slow, f))
    assert n_ok > 400 and n_err > 400
    with pytest.raises(CodecError, match="must be bytes"):
        codec.decode_joint_state("not bytes")


@pytest.mark.parametrize("frame_id", ["world", "", "abc", "wrist_frame"])
def test_pose_encoder_bytes_equal_rosbags(frame_id):
    from teleop.bus.layouts import PoseStampedEncoder

    rng = np.random.default_rng(len(frame_id))
    enc = PoseStampedEncoder(frame_id)
    for stamp_s in (0.0, 1.5, 7.9999999999, float(rng.uniform(0, 1e6))):
        p, q = rng.normal(size=3), rng.normal(size=4)
        assert enc.encode(p, q, stamp_s) == codec.encode(codec.POSE_STAMPED,
                                                         codec.pose_stamped(p, q, stamp_s=stamp_s, frame_id=frame_id))
    with pytest.raises(CodecError, match="pos_m"):
        enc.encode(np.zeros(2), np.zeros(4), 1.0)

