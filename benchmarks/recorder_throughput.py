"""Recorder throughput: how fast bus messages become MCAP, and whether real-time Zenoh
traffic at (multiples of) the session rates is recorded without drops.

Usage: ``.venv/bin/python benchmarks/recorder_throughput.py [--seconds S]``

1. Burst (LocalBus): the session mix of topics, published back to back; reports the
   callback rate (what the bus side sustains) and the end-to-end rate until every message
   is in the file, per compression and with/without payload validation.
2. Real time (two ZenohBus sessions on loopback, one process): the session traffic at 1x,
   4x and 8x its rates (1x = 1,710 messages/s); reports received/published and drops.
3. The same with the recorder in its own process (``exograsp record``), as deployed.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import time
from pathlib import Path

from hardware.clock import SimClock, WallClock
from recordings.recorder import Recorder, RecorderConfig
from recordings.traffic import SessionTraffic, run_traffic
from teleop.bus import BusConfig, LocalBus, ZenohBus


class _Capture:
    """A bus stand-in that only records what SessionTraffic would publish."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []

    def publisher(self, key):
        items = self.items

        class _P:
            def put(self, payload):
                items.append((key, payload))

        return _P()


def burst(tmp: Path, seconds: float, cases=None) -> dict:
    """Prints and returns {(compression, validate): (callback msg/s, end-to-end msg/s)} and the traffic's msg/s."""
    cap = _Capture()
    run_traffic(SessionTraffic(cap, SimClock()), seconds)
    items = cap.items
    mbytes = sum(len(p) for _, p in items) / 1e6
    print(f"burst: {len(items)} messages ({mbytes:.1f} MB) = {seconds:.0f} s of session traffic")
    print(f"  {'compression':<12}{'validate':<10}{'callback msg/s':>16}{'end-to-end msg/s':>18}{'MB/s':>8}"
          f"{'ratio':>7}{'dropped':>9}")
    out = {"traffic_msg_s": len(items) / seconds}
    for compression, validate in cases or [(c, v) for c in ("zstd", "lz4", "none") for v in (True, False)]:
        if True:
            path = tmp / f"burst_{compression}_{validate}.mcap"
            clock = SimClock()
            with LocalBus() as bus:
                rec = Recorder(bus, path, {}, clock, config=RecorderConfig(compression=compression, validate=validate))
                pubs = {k: bus.publisher(k) for k in {k for k, _ in items}}
                t0 = time.perf_counter()
                for key, payload in items:
                    pubs[key].put(payload)
                t_cb = time.perf_counter() - t0
                stats = rec.close()
                t_all = time.perf_counter() - t0
            dropped = sum(c.dropped for c in stats.values())
            print(f"  {compression:<12}{str(validate):<10}{len(items) / t_cb:16.0f}{len(items) / t_all:18.0f}"
                  f"{mbytes / t_all:8.1f}{mbytes * 1e6 / path.stat().st_size:7.1f}{dropped:9d}")
            out[(compression, validate)] = (len(items) / t_cb, len(items) / t_all)
    return out


def bench(quick: bool):
    """Rows for ``exograsp bench``: the recorder's end-to-end rate against the session's traffic rate."""
    from exograsp.bench import Row

    with tempfile.TemporaryDirectory() as tmp:
        r = burst(Path(tmp), 1.0 if quick else 10.0, cases=[("zstd", True)])
    return [Row("recorder end-to-end rate (burst, zstd, validated)", r[("zstd", True)][1], "msg/s",
                "session traffic rate", r["traffic_msg_s"]),
            Row("recorder callback rate (burst)", r[("zstd", True)][0], "msg/s", "session traffic rate",
                r["traffic_msg_s"])]


def realtime(tmp: Path, seconds: float) -> None:
    print(f"real time over Zenoh (loopback, one process), {seconds:.0f} s per rate:")
    print(f"  {'rate':<6}{'published':>10}{'received':>10}{'written':>9}{'dropped':>9}{'msg/s':>8}")
    for factor in (1, 4, 8):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        with ZenohBus(BusConfig(listen=(endpoint,))) as rbus, ZenohBus(BusConfig(connect=(endpoint,))) as pbus:
            rec = Recorder(rbus, tmp / f"rt_{factor}.mcap", {}, WallClock())
            traffic = SessionTraffic(pbus, WallClock(), rate_scale=factor)  # declares the publishers
            time.sleep(1.0)  # let Zenoh propagate the declarations before counting
            sent = run_traffic(traffic, seconds)
            time.sleep(0.5)
            stats = rec.close()
        received = sum(c.received for c in stats.values())
        written = sum(c.written for c in stats.values())
        dropped = sum(c.dropped for c in stats.values())
        print(f"  {factor}x{'':<4}{sent:10d}{received:10d}{written:9d}{dropped:9d}{sent / seconds:8.0f}")
        short = {k: n - stats[k].received for k, n in traffic.published.items() if k in stats and n > stats[k].received}
        if short:
            print(f"      not received (lost by the transport, before the recorder): {short}")


def realtime_process(tmp: Path, seconds: float) -> None:
    """The deployment shape: ``exograsp record`` in its own process, traffic from this one."""
    import signal
    import subprocess
    import sys

    from recordings.reader import Recording

    print(f"real time over Zenoh, recorder in its own process ('exograsp record'), {seconds:.0f} s per rate:")
    print(f"  {'rate':<6}{'published':>10}{'in file':>10}{'lost':>7}{'msg/s':>8}")
    exe = Path(sys.executable).parent / "exograsp"
    for factor in (1, 4, 8):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        proc = subprocess.Popen([str(exe), "record", "--out", str(tmp), "--listen", endpoint,
                                 "--session-id", f"proc_{factor}"], stdout=subprocess.PIPE, text=True)
        proc.stdout.readline()
        with ZenohBus(BusConfig(connect=(endpoint,))) as pbus:
            traffic = SessionTraffic(pbus, WallClock(), rate_scale=factor)  # declares the publishers
            time.sleep(1.0)  # let Zenoh propagate the declarations before counting
            sent = run_traffic(traffic, seconds)
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
        with Recording(tmp / f"proc_{factor}.mcap") as rec:
            counts = rec.message_counts
        in_file = sum(counts.values())
        print(f"  {factor}x{'':<4}{sent:10d}{in_file:10d}{sent - in_file:7d}{sent / seconds:8.0f}")
        short = {k: n - counts.get(k, 0) for k, n in traffic.published.items() if n > counts.get(k, 0)}
        if short:
            print(f"      missing per topic: {short}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="traffic duration per run (default 5)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        burst(Path(tmp), 2 * args.seconds)
        realtime(Path(tmp), args.seconds)
        realtime_process(Path(tmp), args.seconds)


if __name__ == "__main__":
    main()
