"""SVH serial driver over a pseudo-terminal: command/feedback round trips per second, and
whether the hand node's 1 kHz loop is ever blocked by serial I/O.

Usage: ``.venv/bin/python benchmarks/svh_serial_roundtrip.py [--seconds 3]``.

The emulator runs in its own process (``exograsp emulate svh``, 0.78 ms per frame, as the
hand: 72 bytes at 921600 baud). Measured in this process, with the real driver:

1. ``SET_CONTROL_COMMAND_ALL`` round trips back to back (``send``): rate and latency
   percentiles. Target: >= 500 per second (the link's ceiling is ~1.2 kHz).
2. The stream thread as fast as the link goes (``stream_hz=0``), with 1, 2
   and 4 (the default) frames in flight: round trips (replies) per second.
3. A ``HandNode`` on an in-process bus at 1 kHz (wall clock) with the default 500 Hz
   stream: durations of ``driver.read()``/``driver.write()`` and of whole node steps. The
   loop is not blocked by serial I/O when those stay far below one frame time (0.78 ms):
   they only copy arrays; what remains is the interpreter's GIL hand-over.
The machine is shared: numbers vary with its load (printed with them).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time

import numpy as np

from hardware.clock import WallClock
from hardware.svh_serial import SvhSerialConfig, SvhSerialHand
from hardware.svh_serial import protocol as p
from hardware.svh_serial.link import ReplyTimeoutError
from hardware.types import HandCommand


def _pct(x_s, q) -> str:
    return " ".join(f"p{k} {np.percentile(x_s, k) * 1e6:.0f} us" for k in q)


def _emulator() -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "exograsp", "emulate", "svh", "--speed-gain", "100"],
                            stdout=subprocess.PIPE, text=True, env={**os.environ})
    return proc, proc.stdout.readline().strip()


def roundtrips(drv: SvhSerialHand, seconds: float) -> None:
    drv.stop_stream()
    targets = p.pack_targets_all(drv.tick_map.idle_ticks)
    lat, lost, t_end = [], 0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t0 = time.perf_counter()
        try:
            drv.send(p.Cmd.SET_CONTROL_COMMAND_ALL, 0, targets, retries=0)
        except ReplyTimeoutError:
            lost += 1
            continue
        lat.append(time.perf_counter() - t0)
    print(f"1. back-to-back round trips: {len(lat) / seconds:.0f} /s (target >= 500); latency {_pct(lat, (50, 99))}, "
          f"max {max(lat) * 1e3:.2f} ms; {lost} replies later than the 50 ms timeout", flush=True)


def stream_rate(port: str, seconds: float, window: int) -> None:
    drv = SvhSerialHand(SvhSerialConfig(port=port, stream_hz=0.0, stream_window=window, lost_after_s=2.0))
    drv.connect()
    drv.home()
    try:
        n0, t0 = drv.link.received, time.perf_counter()
        time.sleep(seconds)
        rate = (drv.link.received - n0) / (time.perf_counter() - t0)
        c = drv.counters()
        print(f"2. stream thread as fast as the link goes, window {window}: {rate:.0f} command/feedback round trips/s "
              f"(target >= 500); timeouts {c['timeouts']}, dropped {c['unexpected']}", flush=True)
    finally:
        drv.disconnect()


def node_loop(drv: SvhSerialHand, seconds: float) -> None:
    from teleop.bus import LocalBus
    from teleop.nodes import HandNode
    from teleop.runner import run_realtime

    drv.start_stream()
    bus, clock = LocalBus(), WallClock()
    node = HandNode(drv, bus, clock)
    io_s, step_s = [], []
    read, write, step = drv.read, drv.write, node.step

    def timed(fn, out):
        def wrapper(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                out.append(time.perf_counter() - t0)
        return wrapper

    drv.read, node.step = timed(read, io_s), timed(step, step_s)
    write_s: list[float] = []
    rng = np.random.default_rng(0)

    def writer(k: int) -> None:  # a new target every 10 ms, as the teleop node sends them
        if k % 10 == 0:
            t0 = time.perf_counter()
            write(HandCommand(channel_target_rad=rng.uniform(0.1, 0.6, 9)))
            write_s.append(time.perf_counter() - t0)

    stats = run_realtime([node], threading.Event(), duration_s=seconds, clock=clock, on_cycle=writer)
    print(f"3. hand node at 1 kHz: read() {_pct(io_s, (50, 99, 99.9))}, max {max(io_s) * 1e6:.0f} us; "
          f"write() {_pct(write_s, (50, 99))}, max {max(write_s) * 1e6:.0f} us", flush=True)
    print(f"   node step {_pct(step_s, (50, 99, 99.9))}, max {max(step_s) * 1e3:.2f} ms; steps over 0.78 ms "
          f"(one frame): {np.mean(np.array(step_s) > 0.78e-3) * 100:.2f} %", flush=True)
    print(f"   loop: {stats.cycles} cycles, mean period {stats.mean_period_s * 1e3:.3f} ms, overruns {stats.overruns}, "
          f"p99 jitter {stats.p99_jitter_s * 1e3:.2f} ms; stream {drv.link.received} replies, "
          f"{drv.link.timeouts} timeouts", flush=True)
    drv.read = read


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds per measurement (default 3)")
    args = parser.parse_args()
    print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    emu, port = _emulator()
    try:
        drv = SvhSerialHand(SvhSerialConfig(port=port, lost_after_s=2.0))  # measure, do not stop, on a loaded machine
        drv.connect()
        drv.home()
        try:
            roundtrips(drv, args.seconds)
            node_loop(drv, args.seconds)
        finally:
            drv.disconnect()
        for window in (1, 2, 4):
            stream_rate(port, args.seconds, window)
    finally:
        emu.terminate()
        emu.wait(timeout=10)


if __name__ == "__main__":
    main()
