"""teleop.bus and teleop.bus.topics: LocalBus semantics, real Zenoh peers on loopback with
scouting off, per-topic QoS, callback faults contained, CLI endpoint arguments."""

from __future__ import annotations

import argparse
import socket
import threading
import time

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import svh, uhex
from teleop.bus import codec, topics
from teleop.bus import BusConfig, LocalBus, ZenohBus, add_bus_arguments, bus_config_from_args
from teleop.bus.local import _keyexpr_matches
from teleop.errors import BusError


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout_s: float = 15.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


# ---------------------------------------------------------------- topics


def test_topic_table_matches_the_contract():
    assert topics.TOPICS[topics.HAND_COMMANDS].names == svh.CHANNEL_FULL_NAMES
    assert topics.TOPICS[topics.HAND_JOINT_STATES].names == svh.JOINT_FULL_NAMES
    assert topics.TOPICS[topics.EXO_JOINT_STATES].names == uhex.JOINT_FULL_NAMES
    assert len(topics.TOPICS[topics.EXO_MOTOR_COMMANDS].names) == 5
    assert topics.TOPICS[topics.HAND_CHANNEL_STATES].units["effort"] == "A"
    for spec in topics.TOPICS.values():
        assert spec.key.startswith("exograsp/")
        assert isinstance(getattr(zenoh.Priority, spec.priority), zenoh.Priority)
        codec.msgdef_text(spec.msg_type)  # a known Humble type
        if spec.msg_type == codec.JOINT_STATE:
            assert spec.names and set(spec.units) == {"position", "velocity", "effort"}
    cmd, state, ev = (topics.TOPICS[k] for k in (topics.HAND_COMMANDS, topics.HAND_CHANNEL_STATES, topics.EVENTS))
    assert cmd.reliable and cmd.express and cmd.priority == "REAL_TIME" and not cmd.congestion_block
    assert not state.reliable and not state.congestion_block
    assert ev.reliable and ev.congestion_block
    assert topics.TOPICS[topics.HAND_COMMANDS].rate_hz == 100 and state.rate_hz == 200
    assert topics.TOPICS[topics.FEEDBACK].rate_hz == topics.TOPICS[topics.RENDERING].rate_hz == 100


def test_unknown_topic_lists_valid_keys():
    with pytest.raises(BusError, match="exograsp/hand/commands"):
        topics.topic("exograsp/hand/comands")
    assert topics.qos("mytool/points") == topics.DEFAULT_QOS


# ---------------------------------------------------------------- LocalBus


def test_local_bus_delivers_synchronously_in_order():
    got = []
    with LocalBus() as bus:
        bus.subscribe("exograsp/hand/*", lambda k, p: got.append(("a", k, p)))
        bus.subscribe("exograsp/**", lambda k, p: got.append(("b", k, p)))
        sub = bus.subscribe("exograsp/exo/joint_states", lambda k, p: got.append(("c", k, p)))
        pub = bus.publisher(topics.HAND_COMMANDS)
        pub.put(b"1")
        assert got == [("a", topics.HAND_COMMANDS, b"1"), ("b", topics.HAND_COMMANDS, b"1")]
        bus.publisher(topics.EXO_JOINT_STATES).put(memoryview(b"2"))
        assert got[2:] == [("b", topics.EXO_JOINT_STATES, b"2"), ("c", topics.EXO_JOINT_STATES, b"2")]
        sub.close()
        bus.publisher(topics.EXO_JOINT_STATES).put(b"3")
        assert got[4:] == [("b", topics.EXO_JOINT_STATES, b"3")]
        assert pub.count == 1
        with pytest.raises(BusError, match="wildcards"):
            bus.publisher("exograsp/*")
        with pytest.raises(BusError, match="empty chunks"):
            bus.publisher("exograsp//x")
        with pytest.raises(BusError, match="invalid key expression"):
            bus.subscribe("exograsp/*_states", lambda k, p: None)
    with pytest.raises(BusError, match="closed"):
        bus.publisher(topics.HAND_COMMANDS)


def test_local_bus_contains_callback_errors():
    got = []
    with LocalBus() as bus:
        bus.subscribe("exograsp/**", lambda k, p: 1 / 0)
        bus.subscribe("exograsp/**", lambda k, p: got.append(p))
        for _ in range(3):
            bus.publisher(topics.STATUS).put(b"x")
        assert got == [b"x"] * 3
        assert bus.callback_errors.counts[topics.STATUS] == 3
        assert "ZeroDivisionError" in bus.callback_errors.last_error


chunk = st.sampled_from(["a", "b", "cd", "*", "**"])


@settings(max_examples=300, deadline=None)
@given(st.lists(chunk, min_size=1, max_size=5), st.lists(st.sampled_from(["a", "b", "cd"]), min_size=1, max_size=5))
def test_local_matching_agrees_with_zenoh(expr_chunks, key_chunks):
    expr, key = "/".join(expr_chunks), "/".join(key_chunks)
    try:
        ke = zenoh.KeyExpr.autocanonize(expr)
    except zenoh.ZError:
        return
    assert _keyexpr_matches(str(ke), key) == ke.intersects(zenoh.KeyExpr(key))


# ---------------------------------------------------------------- ZenohBus


def test_config_validation_and_the_specs_bus_table(tmp_path):
    from exograsp.spec import SpecError
    from exograsp.spec_io import load_spec

    with pytest.raises(BusError, match="needs a protocol"):
        BusConfig(connect=("127.0.0.1:7447",))
    with pytest.raises(BusError, match="peer, client, router"):
        BusConfig(mode="mesh")
    with pytest.raises(SpecError, match="bus.endpoints: unknown key; valid keys of .bus.: connect, listen, mode"):
        load_spec(values={"bus.endpoints": []})
    with pytest.raises(SpecError, match="bus: bus mode must be one of peer, client, router"):
        load_spec(values={"bus.mode": "mesh"})
    path = tmp_path / "site.toml"
    path.write_text('[bus]\nlisten = ["tcp/0.0.0.0:7447"]\nmulticast_scouting = true\n')
    assert load_spec(path).bus == BusConfig(listen=("tcp/0.0.0.0:7447",), multicast_scouting=True)


def test_bus_arguments_are_repeatable():
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    args = p.parse_args(["--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2", "--listen", "tcp/127.0.0.1:3"])
    c = bus_config_from_args(args)
    assert c.connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2") and c.listen == ("tcp/127.0.0.1:3",)
    assert bus_config_from_args(p.parse_args([])) == BusConfig()


def test_two_zenoh_peers_exchange_cdr_messages():
    port = free_port()
    with ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",))) as a, \
            ZenohBus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",))) as b:
        got, lock = [], threading.Lock()

        def on_msg(key, payload):
            with lock:
                got.append((key, codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, payload))))

        b.subscribe("exograsp/hand/**", on_msg)
        encodings = []
        b.session.declare_subscriber(topics.HAND_COMMANDS, lambda sample: encodings.append(str(sample.encoding)))
        b.subscribe("exograsp/hand/**", lambda k, p: (_ for _ in ()).throw(RuntimeError("boom")))
        pub = a.publisher(topics.HAND_COMMANDS)
        assert pub._pub.priority == zenoh.Priority.REAL_TIME
        assert pub._pub.congestion_control == zenoh.CongestionControl.DROP
        assert pub._pub.reliability == zenoh.Reliability.RELIABLE
        assert a.publisher(topics.EVENTS)._pub.congestion_control == zenoh.CongestionControl.BLOCK
        assert a.publisher(topics.HAND_CHANNEL_STATES)._pub.reliability == zenoh.Reliability.BEST_EFFORT

        warmup = codec.joint_state(svh.CHANNEL_FULL_NAMES, [0.5] * 9, stamp_s=2.0)
        # Links come up asynchronously: publish until the first sample arrives.
        assert wait_for(lambda: (pub.put(codec.encode(codec.JOINT_STATE, warmup)), bool(got))[1]), "no link"
        for i in range(20):  # a command stream (1 kHz), not a burst: congestion control is "drop"
            pub.put(codec.encode(codec.JOINT_STATE, codec.joint_state(svh.CHANNEL_FULL_NAMES, [i / 100] * 9)))
            time.sleep(0.001)
        assert wait_for(lambda: got[-1][1].position[0] == 0.19), [m.position[0] for _, m in got]
        key, last = got[-1]
        assert key == topics.HAND_COMMANDS and last.names == svh.CHANNEL_FULL_NAMES
        # Reliable and in order: every command arrived, none twice, none swapped.
        assert [m.position[0] for _, m in got if m.position[0] != 0.5] == [i / 100 for i in range(20)]
        assert b.callback_errors.counts[topics.HAND_COMMANDS] == len(got)  # the faulty callback, contained
        assert encodings[-1] == "application/cdr;sensor_msgs/msg/JointState"


def test_rendezvous_default_meshes_peers_and_survives_the_first_leaving():
    rv = f"tcp/127.0.0.1:{free_port()}"
    first = ZenohBus(BusConfig(rendezvous=rv))
    second = ZenohBus(BusConfig(rendezvous=rv))  # the port is taken: joins through it
    third = ZenohBus(BusConfig(rendezvous=rv))
    try:
        got = []
        third.subscribe(topics.STATUS, lambda k, p: got.append(p))
        pub = second.publisher(topics.STATUS)
        assert wait_for(lambda: (pub.put(b"one"), bool(got))[1])
        time.sleep(0.5)  # let gossip link second and third directly
        first.close()
        got.clear()
        assert wait_for(lambda: (pub.put(b"two"), bool(got))[1])
        assert got[-1] == b"two"
    finally:
        for bus in (first, second, third):
            bus.close()


def test_bad_endpoint_is_a_bus_error():
    with pytest.raises(BusError, match="cannot open the Zenoh session"):
        ZenohBus(BusConfig(listen=("tcp/999.1.1.1:1",)))


def test_docs_list_every_topic_with_its_qos():
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "bus.md").read_text()
    rows = {line.split("|")[1].strip(" `"): line for line in doc.splitlines() if line.startswith("| `exograsp/")}
    assert set(rows) == set(topics.TOPICS)
    for key, spec in topics.TOPICS.items():
        cells = [c.strip() for c in rows[key].split("|")]
        assert cells[2].startswith(spec.msg_type.split("/")[-1])
        assert cells[3] == (f"{spec.rate_hz:g}" if spec.rate_hz else "on change")
        qos = cells[6]
        assert qos.startswith("reliable" if spec.reliable else "best effort")
        assert ("block" if spec.congestion_block else "drop") in qos and spec.priority in qos
        assert ("express" in qos) == spec.express
