"""The processes of a real-time session: starting a node process with its scheduling
(``Child``, ``scheduling``) and watching the bus for one status line (``StatusBoard``)."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from hardware import uhex
from teleop.bus import codec, topics

log = logging.getLogger(__name__)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def scheduling(increment: int, cpu: int | None):
    """``preexec_fn`` that changes the child's niceness and pins it to ``cpu`` (a warning on
    its stderr if refused). A node's real-time policy is not set here but by the node itself
    when its loop starts (``exograsp node --loop-fifo-priority``): a process started under
    ``SCHED_FIFO`` would run its whole start-up (imports, models, the bus) above every other
    process's threads, and starved the recorder's for ~0.13 s twice at a session's start."""

    def apply() -> None:
        try:
            if increment:
                os.nice(increment)
            if cpu is not None:
                os.sched_setaffinity(0, {cpu % os.cpu_count()})
        except OSError as exc:
            print(f"warning: cannot raise the priority or pin the process: {exc}", file=sys.stderr)

    return apply if increment or cpu is not None else None


class Child:
    """One node process; stdout and stderr go to ``log_dir/<name>.log``, the final summary
    JSON line (``"event": "stopped"``) is kept in ``summary``, and in ``summaries`` under its
    ``"node"`` (a process running two nodes prints one line each)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, nice: int = 0, cpu: int | None = None) -> None:
        self.name, self.argv = name, argv
        self.summary: dict | None = None
        self.summaries: dict[str, dict] = {}
        self.ready = threading.Event()  # set when the child prints {"event": "ready"} (the live view does)
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=scheduling(nice, cpu))
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._log.write(line)
            self._log.flush()
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if not isinstance(msg, dict):
                continue
            if msg.get("event") == "ready":
                self.ready.set()
            if msg.get("event") == "stopped" or "counters" in msg:
                self.summary = msg
                self.summaries[str(msg.get("node", self.name))] = msg

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int:
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", self.name, timeout_s)
                self.proc.kill()
                self.proc.wait()
        self._reader.join(2.0)
        self._log.close()
        return self.proc.returncode


class StatusBoard:
    """The session's view of the bus: newest STATUS, passivity energies, events."""

    def __init__(self, bus) -> None:
        self.status: dict = {}
        self.statuses: list[dict] = []
        self.events: list[dict] = []
        self.energy_j = np.zeros(uhex.N_ACTUATORS)
        self.alpha = np.zeros(uhex.N_ACTUATORS)
        self.min_energy_j = np.zeros(uhex.N_ACTUATORS)
        self.passivity_msgs = 0
        self._lock = threading.Lock()
        bus.subscribe(topics.STATUS, self._on_status)
        bus.subscribe(topics.EVENTS, self._on_event)
        bus.subscribe(topics.PASSIVITY, self._on_passivity)

    def _on_status(self, key, payload) -> None:
        status = codec.json_from_payload(payload)
        with self._lock:
            self.status = status
            self.statuses.append(status)

    def _on_event(self, key, payload) -> None:
        event = codec.json_from_payload(payload)
        with self._lock:
            self.events.append(event)

    def _on_passivity(self, key, payload) -> None:
        js = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, payload))
        with self._lock:
            self.energy_j, self.alpha = js.position, js.effort
            np.minimum(self.min_energy_j, js.position, out=self.min_energy_j)
            self.passivity_msgs += 1

    def line(self, t_s: float, children: dict[str, "Child"]) -> str:
        with self._lock:
            s, e, a, emin = dict(self.status), self.energy_j.copy(), self.alpha.copy(), self.min_energy_j.copy()
        procs = " ".join(f"{n}:{'up' if c.alive() else 'DEAD'}" for n, c in children.items())
        if not s:
            return f"t={t_s:5.1f}s waiting for the teleop node... [{procs}]"
        lat = s.get("latency_ms", {})
        wd = s.get("watchdogs", {})
        wds = " ".join(f"{k}:{'STALE' if v.get('expired') else 'ok'}" for k, v in wd.items())
        return (f"t={t_s:5.1f}s teleop {s.get('rate_hz') or 0:5.1f} Hz ovr {s.get('overruns', 0)} | "
                f"lat p50 {lat.get('p50', float('nan')):.2f} p99 {lat.get('p99', float('nan')):.2f} ms | "
                f"E {e.sum() * 1e3:+.2f} mJ (min {emin.min() * 1e3:+.2f}) alpha {a.max():.3f} | "
                f"wd {wds} hand:{s.get('hand_command')} fb:{s.get('feedback')} | [{procs}]")

