"""Load: the bus and the recorder at 10x the nominal session rates, with a 1 kHz hand node.

Usage: ``.venv/bin/python benchmarks/load_10x.py [--seconds 60] [--scale 10] [--json]``

Three processes on loopback: ``exograsp record`` (listening), ``exograsp node hand --driver
sim`` and this one, which publishes the session's topic mix (``recordings.traffic``) at
``scale`` times its rates (1x: the sum of the topics' rates, 2,110 messages/s; the hand commands then arrive at
``scale`` x 100 Hz at the hand node too). Reports what was published, what the recorder
received, wrote and dropped (per the file's own ``exograsp.recorder_stats`` record), the
messages lost on the bus (published - received), and the hand loop's overruns and shed
commands. Timings on a shared machine vary: say the load when quoting them.

The processes run as ``exograsp session`` runs them: the hand node under ``SCHED_FIFO``
(``--hand-fifo``, the spec's ``process.low_level_fifo_priority``; only its loop thread, see
``exograsp.node_cli.helper_threads_off_the_loop``) and the recorder at ``--recorder-nice``
(where the system refuses, a warning and the normal policy). The load generator is not part
of the system under test: it publishes payloads encoded beforehand (``CachedTraffic``: a
cycle of ``CACHE_TICKS`` distinct messages per topic, so it costs the bus's put only; its
niceness: ``--generator-nice``), so that on two cores its own CPU does not stand in for the
bus's cost.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from exograsp.processes import scheduling
from exograsp.spec import ProcessSpec
from hardware.clock import WallClock
from recordings.mcap_writer import RECORDER_STATS_METADATA
from recordings.reader import Recording
from recordings.traffic import SessionTraffic, run_traffic
from teleop.bus import BusConfig, ZenohBus, codec, topics

#: Distinct messages per topic the cached generator cycles through.
CACHE_TICKS = 400
HAND_NODE_TOPICS = (topics.HAND_JOINT_STATES, topics.HAND_CHANNEL_STATES, topics.OBJECT_POSE, topics.WRIST_POSE)


class CachedTraffic(SessionTraffic):
    """``SessionTraffic`` whose payloads are encoded once (``CACHE_TICKS`` ticks of them)
    and then replayed in a cycle: the same topics, rates and sizes for the cost of a put."""

    def __init__(self, bus, clock, rate_scale: float = 1.0) -> None:
        super().__init__(bus, clock, rate_scale)
        self._cache = {key: [codec.encode(topics.TOPICS[key].msg_type, self._message(key, i * self.period_s))
                             for i in range(CACHE_TICKS)] for key in self._pubs}

    def step(self) -> int:
        sent, i = 0, self._tick % CACHE_TICKS
        for key, pub in self._pubs.items():
            if self._tick % self._every[key]:
                continue
            pub.put(self._cache[key][i])
            self.published[key] += 1
            sent += 1
        self._tick += 1
        return sent


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _start(argv: list[str], ready: str, bus=None, ack: str = "", preexec=None) -> subprocess.Popen:
    """Start ``exograsp ARGV`` and wait for its ``ready`` line; a node is acknowledged on
    CONTROL (as ``exograsp session`` does) through ``bus``."""
    proc = subprocess.Popen([sys.executable, "-m", "exograsp", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=preexec)
    if bus is not None:
        pub = bus.publisher(topics.CONTROL)
        for _ in range(600):
            pub.put(codec.json_payload({"ack": [ack]}))
            if select.select([proc.stdout], [], [], 0.1)[0]:
                break
    line = proc.stdout.readline()
    if ready not in line:
        proc.kill()
        raise RuntimeError(f"{argv[0]} did not start: {line!r} {proc.stderr.read()[-2000:]}")
    return proc


def _stop(proc: subprocess.Popen) -> tuple[int, str, str]:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err


def run_load(seconds: float, scale: float, out_dir: Path, hand_fifo: int = ProcessSpec.low_level_fifo_priority,
             recorder_nice: int = ProcessSpec.recorder_nice, generator_nice: int = 0, cached: bool = True) -> dict:
    endpoint = _free_endpoint()
    recorder = _start(["record", "--out", str(out_dir), "--session-id", "load", "--listen", endpoint,
                       "--flush-period", "0.25"], "recording to", preexec=scheduling(recorder_nice, None))
    bus = ZenohBus(BusConfig(connect=(endpoint,)))
    hand = _start(["node", "hand", "--driver", "sim", "--connect", endpoint, "--listen", "tcp/127.0.0.1:0",
                   "--loop-fifo-priority", str(hand_fifo)], '"ready"', bus, "hand")
    if generator_nice:
        os.nice(generator_nice)
    try:
        with bus:
            traffic = (CachedTraffic if cached else SessionTraffic)(bus, WallClock(), rate_scale=scale)
            time.sleep(1.0)  # links up
            t0 = time.monotonic()
            run_traffic(traffic, seconds)
            elapsed_s = time.monotonic() - t0
            time.sleep(0.5)
        hand_rc, hand_out, hand_err = _stop(hand)
        rec_rc, _, _ = _stop(recorder)
    finally:
        for p in (hand, recorder):
            if p.poll() is None:
                p.kill()
    node = json.loads(hand_out.strip().splitlines()[-1])
    with Recording(out_dir / "load.mcap") as rec:
        stats = rec.metadata_values(RECORDER_STATS_METADATA)
    # the hand node publishes its own states and poses too: the bus loss counts the others
    published = {k: n for k, n in traffic.published.items() if k not in HAND_NODE_TOPICS}
    per_topic = {k: {"published": n, **{f: stats.get(k, {}).get(f, 0) for f in ("received", "written", "dropped",
                                                                                  "rejected")}}
                 for k, n in published.items()}
    total = {f: sum(t[f] for t in per_topic.values()) for f in ("published", "received", "written", "dropped",
                                                                 "rejected")}
    rate = node["rate"]
    return {
        "seconds": round(elapsed_s, 2), "scale": scale, "messages_per_s": round(sum(traffic.published.values()) / elapsed_s),
        "nominal_messages_per_s": round(scale * sum(topics.TOPICS[k].rate_hz for k in traffic.published)),
        "total": total, "lost_on_bus": total["published"] - total["received"],
        "hand_node": {"cycles": rate["cycles"], "overruns": rate["overruns"],
                      "overrun_fraction": rate["overruns"] / max(rate["cycles"], 1),
                      "max_period_s": rate["max_period_s"], "commands_received": node["counters"]["commands_received"],
                      "commands_shed": node["counters"]["commands_shed"]},
        "exit_codes": {"hand": hand_rc, "record": rec_rc}, "per_topic": per_topic,
        "scheduling": {"hand_fifo": hand_fifo, "recorder_nice": recorder_nice, "generator_nice": generator_nice,
                       "cached_generator": cached, "hand_warnings": [ln for ln in hand_err.splitlines()
                                                                     if ln.startswith("warning")],
                       "load_average_1min": os.getloadavg()[0]},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="traffic duration (default 60)")
    parser.add_argument("--scale", type=float, default=10.0, help="multiple of the session rates (default 10)")
    parser.add_argument("--hand-fifo", type=int, default=ProcessSpec.low_level_fifo_priority,
                        help="SCHED_FIFO priority of the hand node (default: the spec's, 50; 0: normal policy)")
    parser.add_argument("--recorder-nice", type=int, default=ProcessSpec.recorder_nice,
                        help="niceness increment of the recorder (default: the spec's, -10)")
    parser.add_argument("--generator-nice", type=int, default=0, help="niceness increment of this load generator (default 0)")
    parser.add_argument("--encode-live", action="store_true",
                        help="encode every message when it is sent (the generator then costs ~0.6 CPU at 10x)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        result = run_load(args.seconds, args.scale, Path(d), args.hand_fifo, args.recorder_nice, args.generator_nice,
                          not args.encode_live)
    if args.json:
        print(json.dumps(result))
        return
    t, h = result["total"], result["hand_node"]
    print(f"{result['seconds']} s at {result['scale']}x: {result['messages_per_s']}/s published (nominal "
          f"{result['nominal_messages_per_s']}/s); topics the hand node does not publish: {t['published']} published, "
          f"{t['received']} received by the recorder, {t['written']} written, {t['dropped']} dropped, "
          f"{result['lost_on_bus']} lost on the bus")
    print(f"hand node: {h['cycles']} cycles, {h['overruns']} overruns ({100 * h['overrun_fraction']:.2f} %), "
          f"max period {h['max_period_s'] * 1000:.1f} ms, commands {h['commands_received']} received / "
          f"{h['commands_shed']} shed")
    print(f"scheduling: {result['scheduling']}")


if __name__ == "__main__":
    main()
