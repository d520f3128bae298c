"""Hand and exo nodes on a LocalBus in lockstep (SimClock), the runners, and, marked slow,
the `exograsp node` processes over Zenoh on loopback with an independent CDR decoder."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic

from hardware import svh, uhex
from hardware.clock import SimClock
from hardware.driver import DriverState, ExoDriver, HandDriver, SimulatedDevice
from hardware.types import Applied, ExoState, HandState, check_exo_torques, check_hand_targets
from teleop.bus import codec, topics
from teleop.bus import LocalBus
from teleop.errors import TeleopError
from teleop.safety import ExoLimits
from teleop.nodes import ExoNode, ExoNodeConfig, HandNode, HandNodeConfig
from teleop.runner import run_lockstep, run_realtime, schedule

ros_decode = generate_dynamic(codec.JOINT_STATE, codec.msgdef_text(codec.JOINT_STATE))[codec.JOINT_STATE]


# ------------------------------------------------------------------ test doubles (not the sim drivers)


class HandTestDouble(HandDriver, SimulatedDevice):
    """Test double: channels follow their targets with a first-order lag (tau 20 ms)."""

    name = "test-double"

    def __init__(self, clock) -> None:
        super().__init__()
        self.clock, self.q = clock, np.zeros(svh.N_CHANNELS)
        self.target = np.zeros(svh.N_CHANNELS)
        self.writes: list[np.ndarray] = []

    def _do_connect(self): pass
    def _do_home(self): self.q[:] = 0.0
    def _do_disconnect(self): pass

    def _do_read(self) -> HandState:
        cur = 0.5 * (self.target - self.q)
        return HandState(self.clock.now_s(), self.q.copy(), np.zeros(9), cur, 0.1 * cur,
                         svh.joint_positions_from_channels(self.q), np.zeros(20))

    def _do_write(self, command) -> Applied:
        applied = check_hand_targets(command.channel_target_rad)
        self.target = applied.values.copy()
        self.writes.append(self.target)
        return applied

    def advance(self, dt_s: float) -> None:
        self.q += (self.target - self.q) * min(1.0, dt_s / 0.02)

    def object_pose(self):
        return np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0])

    def wrist_pose(self):
        return np.zeros(3), np.array([0.0, 1.0, 0.0, 0.0])


class ExoTestDouble(ExoDriver, SimulatedDevice):
    """Test double: joints move on a sine, actuators at 1 rad/s; records the torques."""

    name = "test-double"

    def __init__(self, clock) -> None:
        super().__init__()
        self.clock, self.torques, self.t_s = clock, [], 0.0

    def _do_connect(self): pass
    def _do_home(self): pass
    def _do_disconnect(self): pass

    def _do_read(self) -> ExoState:
        q = np.full(uhex.N_JOINTS, 0.3 * np.sin(self.t_s))
        return ExoState(self.clock.now_s(), q, np.zeros(14), np.full(5, self.t_s), np.ones(5),
                        self.torques[-1] if self.torques else np.zeros(5))

    def _do_write(self, command) -> Applied:
        applied = check_exo_torques(command.motor_torque_nm, np.full(5, 0.5))
        self.torques.append(applied.values)
        return applied

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


class HalvingPortController:
    def __init__(self):
        self.calls, self.observed, self.applied_nm = 0, 0, []

    def filter(self, q, f, dt_s):
        self.calls += 1
        assert q.shape == (5,) and dt_s == pytest.approx(0.001)
        return 0.5 * np.asarray(f)

    def observe(self, q, dt_s):
        self.observed += 1

    def applied(self, tau_nm):
        self.applied_nm.append(np.array(tau_nm))


def record(bus, key_expr):
    got = []
    bus.subscribe(key_expr, lambda k, p: got.append((k, p)))
    return got


def send(bus, key, names, stamp_s=0.0, **fields):
    bus.publisher(key).put(codec.encode(codec.JOINT_STATE, codec.joint_state(names, stamp_s=stamp_s, **fields)))


# ------------------------------------------------------------------ hand node


def test_hand_node_publishes_at_publish_rate_and_decodes_elsewhere():
    clock, bus = SimClock(), LocalBus()
    node = HandNode(HandTestDouble(clock), bus, clock)
    assert node.driver.state is DriverState.READY
    got = record(bus, "exograsp/**")
    run_lockstep([node], clock, duration_s=1.0)
    keys = [k for k, _ in got]
    assert keys.count(topics.HAND_CHANNEL_STATES) == 200 and keys.count(topics.HAND_JOINT_STATES) == 200
    assert keys.count(topics.OBJECT_POSE) == 200 and node.cycles == 1000
    msg = ros_decode(next(p for k, p in got if k == topics.HAND_JOINT_STATES))
    assert tuple(msg.name) == svh.JOINT_FULL_NAMES and len(msg.effort) == 20
    pos, quat, _ = codec.pose_arrays(codec.decode(codec.POSE_STAMPED, next(p for k, p in got if k == topics.OBJECT_POSE)))
    assert pos.tolist() == [0.1, 0.2, 0.3] and quat.tolist() == [1, 0, 0, 0]
    stamps = [codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, p)).stamp_s
              for k, p in got if k == topics.HAND_CHANNEL_STATES]
    assert np.diff(stamps) == pytest.approx(0.005)


def test_hand_node_obeys_commands_and_rejects_bad_ones():
    clock, bus = SimClock(), LocalBus()
    drv = HandTestDouble(clock)
    node = HandNode(drv, bus, clock)
    target = np.linspace(0.1, 0.5, 9)
    # Names in reverse order are reordered to the channel order.
    send(bus, topics.HAND_COMMANDS, svh.CHANNEL_FULL_NAMES[::-1], position=target[::-1])
    run_lockstep([node], clock, duration_s=0.05)
    np.testing.assert_allclose(drv.target, target)
    assert node.counters()["commands_applied"] == 1  # a target is written once, not every cycle
    bad = [
        b"\x00\x01\x00\x00garbage!",
        codec.encode(codec.STRING, codec.string_msg("hello")),
        codec.encode(codec.JOINT_STATE, codec.joint_state([], position=[0.1] * 8)),
        codec.encode(codec.JOINT_STATE, codec.joint_state([f"j{i}" for i in range(9)], position=[0.1] * 9)),
        codec.encode(codec.JOINT_STATE, codec.joint_state([], position=[np.nan] + [0.1] * 8)),
    ]
    pub = bus.publisher(topics.HAND_COMMANDS)
    for payload in bad:
        pub.put(payload)
        node.step()
    c = node.counters()
    assert c["commands_rejected"] == 5 and c["commands_applied"] == 1
    assert "expected 9 values" in node.inbox.rejects.last_error or "NaN" in node.inbox.rejects.last_error
    np.testing.assert_allclose(drv.target, target)  # the last valid target holds
    run_lockstep([node], clock, duration_s=0.2)
    np.testing.assert_allclose(drv.q, target, atol=1e-3)  # channels moved to the target
    # Out of range: clipped by the driver, counted.
    send(bus, topics.HAND_COMMANDS, [], position=np.full(9, 5.0))
    node.step()
    assert node.counters()["commands_clipped"] == 1
    np.testing.assert_allclose(drv.target, svh.CHANNEL_UPPER_RAD)


def test_hand_node_holds_when_commands_go_stale():
    clock, bus = SimClock(), LocalBus()
    drv = HandTestDouble(clock)
    node = HandNode(drv, bus, clock, HandNodeConfig(command_timeout_s=0.1))
    send(bus, topics.HAND_COMMANDS, [], position=np.full(9, 0.2))
    run_lockstep([node], clock, duration_s=0.3)
    assert len(drv.writes) == 1 and node.stale_cycles == pytest.approx(200, abs=2)
    np.testing.assert_allclose(drv.target, 0.2)
    node.close()
    assert drv.state is DriverState.DISCONNECTED


def test_lockstep_is_deterministic():
    def run():
        clock, bus = SimClock(), LocalBus()
        node = HandNode(HandTestDouble(clock), bus, clock)
        got = record(bus, topics.HAND_CHANNEL_STATES)
        send(bus, topics.HAND_COMMANDS, [], position=np.full(9, 0.3))
        run_lockstep([node], clock, duration_s=0.1)
        return [p for _, p in got]

    a, b = run(), run()
    assert a == b and len(a) == 20


def test_real_sim_hand_in_lockstep_follows_commands_and_publishes_object_pose():
    from hardware.registry import open_hand_driver

    clock, bus = SimClock(), LocalBus()
    node = HandNode(open_hand_driver("sim", obj="sphere", clock=clock), bus, clock)
    got = record(bus, "exograsp/**")
    target = np.array([0.3, 0.3, 0.5, 0.3, 0.5, 0.3, 0.4, 0.4, 0.1])
    send(bus, topics.HAND_COMMANDS, [], position=target)
    run_lockstep([node], clock, duration_s=1.0)
    last = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, [p for k, p in got if k == topics.HAND_CHANNEL_STATES][-1]))
    np.testing.assert_allclose(last.position, target, atol=0.05)
    assert np.all(np.abs(last.effort) <= svh.CURRENT_LIMIT_A + 1e-9)  # effort = motor current [A]
    poses = [codec.pose_arrays(codec.decode(codec.POSE_STAMPED, p)) for k, p in got if k == topics.OBJECT_POSE]
    assert len(poses) == 200 and np.linalg.norm(poses[-1][1]) == pytest.approx(1.0)
    node.close()
    assert node.driver.state is DriverState.DISCONNECTED


# ------------------------------------------------------------------ exo node


def test_exo_node_applies_commands_through_port_controller_and_zeroes_when_stale():
    clock, bus = SimClock(), LocalBus()
    drv, pc = ExoTestDouble(clock), HalvingPortController()
    # the node's loop sees a command at its next poll (1 ms after it was sent): the timeout runs from there
    node = ExoNode(drv, bus, clock, ExoNodeConfig(command_timeout_s=0.0495), port_controller=pc,
                   limits=ExoLimits(torque_max_nm=(0.5,) * 5))
    got = record(bus, "exograsp/exo/*")
    node.step()
    assert drv.torques[-1].tolist() == [0.0] * 5  # no command yet: zero torque
    send(bus, topics.EXO_MOTOR_COMMANDS, uhex.ACTUATOR_FULL_NAMES, effort=[0.2, 0.4, -0.2, 2.0, 0.0])
    for _ in range(50):  # within the 49.5 ms timeout: the command is re-applied every cycle
        clock.advance_s(0.001)
        node.step()
    assert pc.calls == 50
    np.testing.assert_allclose(drv.torques[-1], [0.1, 0.2, -0.1, 0.5, 0.0])  # halved, then clipped at 0.5
    assert node.counters()["torques_clipped"] == 50
    clock.advance_s(0.001)  # now 50 ms since the node saw it: stale
    node.step()
    assert drv.torques[-1].tolist() == [0.0] * 5 and pc.calls == 50
    assert node.counters()["stale_cycles"] == 2 and pc.observed == 2  # stale: observed only
    # the controller is told what the driver really applied: clipped at 0.5, zero when stale
    np.testing.assert_allclose(pc.applied_nm[-2], [0.1, 0.2, -0.1, 0.5, 0.0])
    assert pc.applied_nm[-1].tolist() == [0.0] * 5 and len(pc.applied_nm) == 52
    motor = [codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, p)) for k, p in got if k == topics.EXO_MOTOR_STATES]
    assert motor[-1].names == uhex.ACTUATOR_FULL_NAMES and motor[-1].velocity.tolist() == [1.0] * 5
    assert sum(k == topics.EXO_JOINT_STATES for k, _ in got) == 11  # every 5th of 52 cycles
    send(bus, topics.EXO_MOTOR_COMMANDS, [], effort=[0.1] * 5)
    bus.publisher(topics.EXO_MOTOR_COMMANDS).put(b"\x00\x01\x00\x00\xff\xff\xff\xff")
    node.step()
    assert node.counters()["commands_rejected"] == 1
    np.testing.assert_allclose(drv.torques[-1], 0.05)
    node.close()
    assert drv.torques[-1].tolist() == [0.0] * 5 and drv.state is DriverState.DISCONNECTED


def test_exo_node_survives_a_non_finite_encoder_angle_with_zero_torque():
    """Fault injection: a NaN encoder angle. The passivity controller refuses it (counted), the
    safety guard latches the e-stop (an encoder fault), the 1 kHz node keeps running with zero
    torque and applies torque again only after an explicit reset."""
    from teleop.passivity import PassivityController

    class NanVelocityExo(ExoTestDouble):
        def _do_read(self) -> ExoState:
            s = super()._do_read()
            q = np.array(s.motor_position_rad, dtype=float)
            q[1] = np.nan if len(self.torques) == 10 else q[1]
            return ExoState(s.stamp_s, s.joint_position_rad, s.joint_velocity_rad_s, q, s.motor_velocity_rad_s,
                            s.motor_torque_nm)

    clock, bus = SimClock(), LocalBus()
    drv = NanVelocityExo(clock)
    node = ExoNode(drv, bus, clock, ExoNodeConfig(), port_controller=PassivityController(0.001))
    send(bus, topics.EXO_MOTOR_COMMANDS, uhex.ACTUATOR_FULL_NAMES, effort=[-0.1] * 5)  # resisting the 1 rad/s flexion: passive
    for _ in range(20):
        clock.advance_s(0.001)
        node.step()
    assert node.counters()["port_errors"] == 1
    assert np.all(np.abs(drv.torques[9]) > 0)  # torque before the fault
    assert all(t.tolist() == [0.0] * 5 for t in drv.torques[10:])  # the faulty cycle and after: stopped
    assert node.counters()["estop_latched"] == 1 and node.safety.published[0]["reason"] == "non-finite encoder reading"
    bus.publisher(topics.ESTOP).put(codec.json_payload({"action": "reset", "source": "test"}))
    for _ in range(5):
        clock.advance_s(0.001)
        node.step()
    assert np.all(np.abs(drv.torques[-1]) > 0)  # torque again after the reset
    node.close()


def test_node_configs_from_the_spec(tmp_path):
    from exograsp.spec import base_config
    from exograsp.spec_io import load_spec

    path = tmp_path / "nodes.toml"
    path.write_text("[hand]\nrate_hz = 500.0\npublish_hz = 100.0\n[exo]\ncommand_timeout_s = 0.02\n")
    spec = load_spec(path)
    assert base_config(spec.hand, HandNodeConfig) == HandNodeConfig(rate_hz=500.0, publish_hz=100.0)
    assert base_config(spec.exo, ExoNodeConfig).command_timeout_s == 0.02
    path.write_text("[hand]\nrate = 5\n")
    with pytest.raises(ValueError, match=r"hand.rate: unknown key; valid keys of \[hand\]: rate_hz"):
        load_spec(path)
    with pytest.raises(ValueError, match="must divide"):
        HandNode(HandTestDouble(SimClock()), LocalBus(), SimClock(), HandNodeConfig(publish_hz=300.0))


def test_real_sim_exo_in_lockstep_applies_torques_and_zeroes_when_stale():
    from hardware.registry import open_exo_driver

    clock, bus = SimClock(), LocalBus()
    node = ExoNode(open_exo_driver("sim", clock=clock), bus, clock)
    got = record(bus, topics.EXO_MOTOR_STATES)
    torque = np.full(5, 0.02)
    for _ in range(10):  # 100 Hz commands for 0.1 s
        send(bus, topics.EXO_MOTOR_COMMANDS, uhex.ACTUATOR_FULL_NAMES, effort=torque)
        run_lockstep([node], clock, duration_s=0.01)
    np.testing.assert_allclose(node.last_torque_nm, torque)
    assert node.stale_cycles == 0
    run_lockstep([node], clock, duration_s=0.1)  # no more commands
    np.testing.assert_allclose(node.last_torque_nm, 0.0)
    assert node.stale_cycles == pytest.approx(60, abs=2)  # last command at 0.09 s: stale after 0.14 s
    last = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, got[-1][1]))
    assert last.names == uhex.ACTUATOR_FULL_NAMES and last.effort.tolist() == [0.0] * 5
    assert len(got) == 40  # 0.2 s at 200 Hz
    node.close()


# ------------------------------------------------------------------ runners


class CountingNode:
    def __init__(self, name, period_s, log):
        self.name, self.period_s, self.log = name, period_s, log

    def step(self):
        self.log.append(self.name)

    def close(self):
        pass


def test_schedule_and_lockstep_rates():
    log = []
    fast, slow = CountingNode("fast", 0.001, log), CountingNode("slow", 0.01, log)
    assert schedule([fast, slow]) == (0.001, [1, 10])
    clock = SimClock()
    assert run_lockstep([slow, fast], clock, duration_s=0.1) == 100
    assert log.count("fast") == 100 and log.count("slow") == 10 and log[:2] == ["slow", "fast"]
    assert clock.now_s() == pytest.approx(0.1)
    with pytest.raises(TeleopError, match="not a multiple"):
        schedule([fast, CountingNode("odd", 0.0015, log)])
    with pytest.raises(TeleopError, match="at least one node"):
        schedule([])


def test_run_realtime_stops_on_event_and_reports_stats():
    log, stop, clock = [], threading.Event(), SimClock()
    node = CountingNode("n", 0.002, log)

    def on_cycle(k):
        if k == 49:
            stop.set()

    stats = run_realtime([node], stop, clock=clock, on_cycle=on_cycle)
    assert len(log) == 50 and stats.overruns == 0
    assert stats.mean_period_s == pytest.approx(0.002)
    log.clear()
    run_realtime([node], threading.Event(), duration_s=0.02, clock=clock)
    assert len(log) == 10


# ------------------------------------------------------------------ processes over Zenoh (slow)

import json  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from mcap_ros2._dynamic import serialize_dynamic  # noqa: E402

ros_encode = serialize_dynamic(codec.JOINT_STATE, codec.msgdef_text(codec.JOINT_STATE))[codec.JOINT_STATE]


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _start_node(*args: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "exograsp", "node", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = proc.stdout.readline()  # {"event": "ready"} once the driver is READY and the bus open
    if '"ready"' not in line:
        proc.kill()
        raise AssertionError(f"node did not start: {line!r} {proc.stderr.read()}")
    return proc


def _stop(proc: subprocess.Popen, signum=signal.SIGTERM) -> dict:
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


class _Listener:
    """The test's own Zenoh session (raw zenoh, not teleop.bus) decoding with mcap_ros2."""

    def __init__(self, connect: list[str]):
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        self.session = zenoh.open(conf)
        self.samples: list[tuple[float, str, object]] = []
        self._sub = self.session.declare_subscriber("exograsp/**", self._on)

    def _on(self, sample) -> None:
        key = str(sample.key_expr)
        if topics.TOPICS.get(key) and topics.TOPICS[key].msg_type == codec.JOINT_STATE:
            self.samples.append((time.monotonic(), key, ros_decode(sample.payload.to_bytes())))

    def of(self, key):
        return [(t, m) for t, k, m in list(self.samples) if k == key]

    def close(self):
        self.session.close()


def _wait(pred, timeout_s=20.0):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and not pred():
        time.sleep(0.05)
    return pred()


@pytest.mark.slow
def test_sim_hand_node_process_publishes_obeys_and_survives_bad_commands():
    endpoint = _free_endpoint()
    # the wrist where the scene puts it, not lowered onto the sphere (the fingers move freely)
    hand = _start_node("hand", "--driver", "sim", "--object", "sphere", "--set", "scenario.wrist_approach=false",
                       "--listen", endpoint)
    listener = _Listener([endpoint])
    try:
        assert _wait(lambda: len(listener.of(topics.HAND_CHANNEL_STATES)) > 10)
        t0, n0 = time.monotonic(), len(listener.of(topics.HAND_CHANNEL_STATES))
        time.sleep(2.0)
        rate_hz = (len(listener.of(topics.HAND_CHANNEL_STATES)) - n0) / (time.monotonic() - t0)
        assert rate_hz >= 100.0, f"hand channel states at {rate_hz:.0f} Hz"
        _, first = listener.of(topics.HAND_CHANNEL_STATES)[-1]
        assert tuple(first.name) == svh.CHANNEL_FULL_NAMES and len(first.effort) == 9
        assert tuple(listener.of(topics.HAND_JOINT_STATES)[-1][1].name) == svh.JOINT_FULL_NAMES

        # Any client may command the hand: raw zenoh + mcap_ros2's serialiser.
        target = [0.5, 0.4, 0.6, 0.4, 0.6, 0.4, 0.5, 0.5, 0.2]
        pub = listener.session.declare_publisher(topics.HAND_COMMANDS)
        bad = [b"garbage", b"\x00\x01\x00\x00\xff\xff\xff\x7f",
               ros_encode({"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
                           "name": [], "position": [0.1] * 3, "velocity": [], "effort": []})]
        for payload in bad:
            pub.put(payload)
        for _ in range(40):  # 100 Hz for 0.4 s
            pub.put(ros_encode({"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
                                "name": list(svh.CHANNEL_FULL_NAMES), "position": target,
                                "velocity": [], "effort": []}))
            time.sleep(0.01)

        def reached():
            _, m = listener.of(topics.HAND_CHANNEL_STATES)[-1]
            return np.allclose(m.position, target, atol=0.05)

        assert _wait(reached, 10.0), listener.of(topics.HAND_CHANNEL_STATES)[-1][1].position
        summary = _stop(hand)
    finally:
        listener.close()
        if hand.poll() is None:
            hand.kill()
    assert summary["event"] == "stopped" and summary["driver_state"] == "disconnected"
    c = summary["counters"]
    assert c["commands_rejected"] == 3 and c["commands_applied"] >= 30
    assert c["published"] > 200 and summary["rate"]["cycles"] > 1000


@pytest.mark.slow
def test_exo_and_hand_node_processes_share_the_bus():
    endpoint = _free_endpoint()
    hand = _start_node("hand", "--driver", "sim", "--listen", endpoint)
    # --no-passivity (teleop.passivity.enabled = false): the port passes the commanded torque through unchanged.
    exo = _start_node("exo", "--driver", "sim", "--connect", endpoint, "--no-passivity")
    listener = _Listener([endpoint])
    try:
        # The exo node's states reach the test through the hand node's endpoint (one mesh).
        assert _wait(lambda: len(listener.of(topics.EXO_JOINT_STATES)) > 20 and
                     len(listener.of(topics.HAND_CHANNEL_STATES)) > 20)
        _, js = listener.of(topics.EXO_JOINT_STATES)[-1]
        assert tuple(js.name) == uhex.JOINT_FULL_NAMES and len(js.position) == 14
        pub = listener.session.declare_publisher(topics.EXO_MOTOR_COMMANDS)
        torque = [0.05, 0.05, 0.05, 0.05, 0.05]
        cmd = ros_encode({"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
                          "name": [], "position": [], "velocity": [], "effort": torque})
        for _ in range(50):  # the teleop rate, 100 Hz, for 0.5 s
            pub.put(cmd)
            time.sleep(0.01)
        efforts = [m.effort for t, m in listener.of(topics.EXO_MOTOR_STATES)[-40:]]
        assert any(np.allclose(e, torque, atol=0.01) for e in efforts), efforts[-3:]
        # commands stale (0.05 s timeout): zero torque; polled, as a loaded machine may delay delivery
        assert _wait(lambda: np.allclose(listener.of(topics.EXO_MOTOR_STATES)[-1][1].effort, 0.0)), \
            listener.of(topics.EXO_MOTOR_STATES)[-1][1].effort
        exo_summary, hand_summary = _stop(exo, signal.SIGINT), _stop(hand)
    finally:
        listener.close()
        for p in (hand, exo):
            if p.poll() is None:
                p.kill()
    assert exo_summary["counters"]["commands_received"] > 0
    assert hand_summary["counters"]["published"] > 20


@pytest.mark.parametrize("argv, message", [
    (["hand", "--driver", "nosuch"], "no hand driver named 'nosuch'; valid names: sim"),
    (["hand", "--driver", "sim", "--object", "teapot"], "unknown object 'teapot'"),
    (["hand", "--set", "hand.options.port=\"/dev/ttyUSB0\""], "hand.options.port: unknown key"),
    (["hand", "--set", "novalue"], "KEY=VALUE"),
    (["hand", "--driver", "sim", "--publish-hz", "300"], "must divide"),
])
def test_node_cli_errors_are_one_clear_line(argv, message, capsys):
    from exograsp.cli import main

    rc = main(["node", *argv, "--duration", "0.1", "--listen", _free_endpoint()])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err


from dataclasses import dataclass  # noqa: E402


@dataclass(frozen=True)
class DoubleConfig:
    seed: int = 0
    program: str = "idle"


class ConfigurableExoTestDouble(ExoTestDouble):
    def __init__(self, config: DoubleConfig | None = None, clock=None, gain: float = 1.0) -> None:
        super().__init__(clock)
        self.config, self.gain = config or DoubleConfig(), gain


def test_a_drivers_options_are_its_config_dataclass_typed_and_checked():
    from exograsp.spec import SpecError
    from exograsp.spec_io import build, driver_options_class

    assert driver_options_class(ConfigurableExoTestDouble) is DoubleConfig
    assert driver_options_class(ExoTestDouble) is None
    assert build(DoubleConfig, {"seed": 3, "program": "wave"}, "exo.options") == DoubleConfig(3, "wave")
    with pytest.raises(SpecError, match=r"exo.options.colour: unknown key; valid keys of \[exo.options\]: seed, program"):
        build(DoubleConfig, {"colour": "red"}, "exo.options")
    with pytest.raises(SpecError, match="exo.options.seed: expected an integer, got 'x'"):
        build(DoubleConfig, {"seed": "x"}, "exo.options")
