"""One-way latency of the exograsp bus over loopback TCP at 1 kHz, process to process.

A subscriber process listens on a free loopback port; this process connects, publishes
9-channel JointStates (the HAND_COMMANDS and HAND_CHANNEL_STATES QoS, one stream each) at
``--rate-hz`` paced by ``teleop.rate.RateLimiter``, with the send time (CLOCK_MONOTONIC,
shared by all processes of the machine) in the header stamp. The subscriber decodes each
message and records ``receive - send``; we print p50 / p99 / max and the losses.

    .venv/bin/python benchmarks/bus_latency.py [--seconds 5] [--rate-hz 1000]
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from hardware import svh  # noqa: E402
from hardware.clock import WallClock  # noqa: E402
from teleop.bus import codec, topics  # noqa: E402
from teleop.bus import BusConfig, ZenohBus  # noqa: E402
from teleop.rate import RateLimiter  # noqa: E402

DONE = "exograsp/bench/done"
STREAMS = (topics.HAND_COMMANDS, topics.HAND_CHANNEL_STATES)


def subscriber(endpoint: str) -> None:
    lat_ns: dict[str, list[int]] = {k: [] for k in STREAMS}
    done = threading.Event()

    def on_msg(key: str, payload: bytes) -> None:
        now_ns = time.monotonic_ns()
        stamp = codec.decode(codec.JOINT_STATE, payload).header.stamp
        lat_ns[key].append(now_ns - (stamp.sec * 1_000_000_000 + stamp.nanosec))

    with ZenohBus(BusConfig(listen=(endpoint,))) as bus:
        for key in STREAMS:
            bus.subscribe(key, on_msg)
        bus.subscribe(DONE, lambda k, p: done.set())
        print("ready", flush=True)
        done.wait(timeout=600)
        time.sleep(0.2)
    print(json.dumps(lat_ns), flush=True)


def publish(endpoint: str, seconds: float, rate_hz: float) -> dict:
    clock = WallClock()
    sent = {k: 0 for k in STREAMS}
    with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
        pubs = {k: bus.publisher(k) for k in STREAMS}
        time.sleep(1.0)  # links up, subscriptions propagated
        limiter = RateLimiter(rate_hz, clock)
        q = np.linspace(0.0, 0.5, svh.N_CHANNELS)
        n = int(seconds * rate_hz)
        for i in range(n):
            key = STREAMS[i % 2]
            t_ns = time.monotonic_ns()
            msg = codec.joint_state(svh.CHANNEL_FULL_NAMES, q, stamp_s=0.0)
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
            pubs[key].put(codec.encode(codec.JOINT_STATE, msg))
            sent[key] += 1
            limiter.sleep()
        bus.publisher(DONE).put(b"done")
        time.sleep(0.5)
    return {"sent": sent, "rate": limiter.stats().as_dict()}


def codec_cost() -> None:
    """Encode / decode time of a 20-joint JointState (what a node pays per message)."""
    import timeit

    q = np.linspace(0.0, 1.0, svh.N_JOINTS)
    msg = codec.joint_state(svh.JOINT_FULL_NAMES, q, q, q, stamp_s=1.0)
    data = codec.encode(codec.JOINT_STATE, msg)
    n = 2000
    enc_s = timeit.timeit(lambda: codec.encode(codec.JOINT_STATE, codec.joint_state(
        svh.JOINT_FULL_NAMES, q, q, q, stamp_s=1.0)), number=n) / n
    dec_s = timeit.timeit(lambda: codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, data)), number=n) / n
    print(f"codec: 20-joint JointState ({len(data)} bytes): build+encode {enc_s * 1e6:.0f} us, "
          f"decode+unpack {dec_s * 1e6:.0f} us")


def measure(seconds: float, rate_hz: float) -> tuple[dict, dict]:
    """(publisher stats, {stream: one-way latencies [us] (n,)}) of one run, subscriber in its own process."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    sub = subprocess.Popen([sys.executable, __file__, "--role", "sub", "--endpoint", endpoint],
                           stdout=subprocess.PIPE, text=True)
    assert sub.stdout.readline().strip() == "ready"
    pub = publish(endpoint, seconds, rate_hz)
    out, _ = sub.communicate(timeout=60)
    lat = json.loads(out.strip().splitlines()[-1])
    return pub, {k: np.asarray(v, dtype=float) * 1e-3 for k, v in lat.items()}


def bench(quick: bool):
    """Rows for ``exograsp bench``: raw Zenoh loopback latency between two processes at 1 kHz."""
    from exograsp.bench import Row

    pub, lat = measure(1.0 if quick else 5.0, 1000.0)
    x = lat[topics.HAND_COMMANDS]
    return [Row("Zenoh loopback one-way latency p50 (process to process, 1 kHz)", float(np.percentile(x, 50)) / 1e3, "ms"),
            Row("Zenoh loopback one-way latency p99", float(np.percentile(x, 99)) / 1e3, "ms"),
            Row("Zenoh loopback messages received", float(x.size), "", "published", float(pub["sent"][topics.HAND_COMMANDS]))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="total messages per second (both streams)")
    ap.add_argument("--role", choices=("main", "sub"), default="main", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default="", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == "sub":
        subscriber(args.endpoint)
        return 0
    codec_cost()
    pub, lat = measure(args.seconds, args.rate_hz)
    r = pub["rate"]
    print(f"publisher: {args.rate_hz:.0f} Hz for {args.seconds:.1f} s, mean period {r['mean_period_s'] * 1e3:.3f} ms, "
          f"p99 jitter {r['p99_jitter_s'] * 1e6:.0f} us, overruns {r['overruns']}")
    for key in STREAMS:
        x = lat[key]  # us
        spec = topics.TOPICS[key]
        qos = f"{'reliable' if spec.reliable else 'best-effort'}, {spec.priority}, express={spec.express}"
        print(f"{key:32s} ({qos}): received {x.size}/{pub['sent'][key]}, one-way latency "
              f"p50 {np.percentile(x, 50):.0f} us, p99 {np.percentile(x, 99):.0f} us, max {x.max():.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
