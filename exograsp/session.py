"""A teleoperation session: its settings and the real-time orchestration of the node
processes.

Real time (``run_realtime_session``)::

    exograsp record ...  ┐
    exograsp node hand   ├─ separate processes, one Zenoh mesh on loopback (or the given
    exograsp node exo    │  --connect/--listen endpoints); this process watches STATUS,
    exograsp node teleop ┘  PASSIVITY and EVENTS and prints one status line

The caller passes the command that starts the recorder (``recorder_argv``), see
``exograsp.session_cli``.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from hardware import uhex
from hardware.config import dataclass_kwargs, read_toml_table
from teleop.bus import codec, topics
from teleop.errors import TeleopConfigError, TeleopError
from teleop.operator_calibration import CalibrationCollector, load_calibration, save_calibration
from teleop.teleop_node import TeleopNodeConfig

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class SessionConfig:
    """One session (defaults documented per field).

    - ``duration_s``: teleoperation time after calibration (20 s).
    - ``seed``: seed of the virtual operator (0: its program's own seed; else added to it,
      so repetitions vary differently); lockstep runs are deterministic for it.
    - ``object_name``: object on the table (``"glass"``; ``sim_backend.objects.OBJECT_NAMES`` or a mesh path).
    - ``program``: the virtual operator's program (``""``: the sim exo's default; the
      ``exograsp session`` command picks one per object).
    - ``operator``: operator id; the calibration is stored as ``<calibration_dir>/<operator>.toml``.
    - ``calibration_dir``: where per-operator calibrations live (``"calibration"``).
    - ``exo_driver`` / ``hand_driver``: driver names (``"sim"``).
    - ``exo_rate_hz`` / ``hand_rate_hz``: low-level loops (1 kHz).
    - ``approach_s``: simulated hand only: time the wrist takes to descend onto the object (0.5 s).
    - ``passivity``: passivity controller at the exo motors (True; off still observes energy).
    - ``passivity_publish_hz``: PASSIVITY rate (100 Hz).
    - ``passivity_max_damping_nm_s_rad``: damping cap per port (5 values; empty: the
      ``PassivityConfig`` default). Compute it from the port's inertia with
      ``teleop.passivity.damping_cap_nm_s_rad`` (the sim session does, for the virtual operator).
    - ``low_level_nice``: niceness of the 1 kHz exo and hand node processes in a real-time
      session (-10: ahead of the teleop node, recorder and other work; needs the right to
      raise priority, else they run at the default with a warning; 0 = leave it).
    - ``low_level_cpus``: the CPUs the exo and hand processes are pinned to, one each
      ((0, 1): they never compete with each other; () = no pinning).
    - ``low_level_fifo_priority``: ``SCHED_FIFO`` priority of those two processes (50; 0 =
      the normal policy): a woken 1 kHz loop preempts whatever else runs on its CPU.
    - ``teleop_fifo_priority``: the same for the 100 Hz teleop node process (40, below the
      low level; 0 = normal). The recorder and this process keep the normal policy.
    - ``teleop``: the teleop node's settings (rate, feedback on/gain/delay, watchdogs).
    """

    duration_s: float = 20.0
    seed: int = 0
    object_name: str = "glass"
    program: str = ""
    operator: str = "virtual"
    calibration_dir: str = "calibration"
    exo_driver: str = "sim"
    hand_driver: str = "sim"
    exo_rate_hz: float = 1000.0
    hand_rate_hz: float = 1000.0
    approach_s: float = 0.5
    low_level_nice: int = -10
    low_level_cpus: tuple[int, ...] = (0, 1)
    low_level_fifo_priority: int = 50
    teleop_fifo_priority: int = 40
    passivity: bool = True
    passivity_publish_hz: float = 100.0
    passivity_max_damping_nm_s_rad: tuple[float, ...] = ()
    teleop: TeleopNodeConfig = field(default_factory=TeleopNodeConfig)

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise TeleopConfigError(f"SessionConfig.duration_s: expected > 0 s, got {self.duration_s!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "SessionConfig":
        data = dataclass_kwargs(cls, data, error=TeleopConfigError)
        if isinstance(data.get("teleop"), dict):
            data["teleop"] = TeleopNodeConfig.from_dict(data["teleop"])
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path) -> "SessionConfig":
        """The ``[session]`` table (with an optional ``[session.teleop]``) of a TOML file."""
        return cls.from_dict(read_toml_table(path, "session", what="session config", error=TeleopConfigError))

    def calibration_path(self) -> Path:
        return Path(self.calibration_dir) / f"{self.operator}.toml"

    def as_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["teleop"] = self.teleop.as_dict()
        return d

    def with_teleop(self, **overrides) -> "SessionConfig":
        return replace(self, teleop=replace(self.teleop, **overrides))



def load_or_calibrate(config: SessionConfig, calibrate):
    """``((Calibration, MappingConfig), calibrated_now)``: the operator's stored calibration,
    or ``calibrate(config)``'s result, stored first."""
    path = config.calibration_path()
    if path.exists():
        log.info("using the stored calibration of %r: %s", config.operator, path)
        return load_calibration(path), False
    if calibrate is None:
        raise TeleopError(f"operator {config.operator!r} has no calibration at {path} and no calibration "
                          "routine was given: run a session that calibrates, or copy the file there")
    log.info("no calibration for %r at %s: running the calibration routine", config.operator, path)
    calibration, mapping_config = calibrate(config)
    save_calibration(path, calibration, mapping_config)
    return (calibration, mapping_config), True


# --------------------------------------------------------------------------- real time
def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _scheduling(increment: int, cpu: int | None, fifo_priority: int = 0):
    """``preexec_fn`` that changes the child's niceness, pins it to ``cpu`` and, with
    ``fifo_priority`` > 0, gives it the real-time ``SCHED_FIFO`` policy (warnings on its
    stderr if refused; the kernel's RT throttling keeps 5 % of each CPU for the rest)."""

    def apply() -> None:
        try:
            if increment:
                os.nice(increment)
            if cpu is not None:
                os.sched_setaffinity(0, {cpu % os.cpu_count()})
            if fifo_priority > 0:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
        except OSError as exc:
            print(f"warning: cannot raise the priority or pin the process: {exc}", file=sys.stderr)

    return apply if increment or cpu is not None or fifo_priority > 0 else None


class _Child:
    """One node process; its stdout JSON lines are parsed (``ready``, final summary)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, nice: int = 0, cpu: int | None = None,
                 fifo_priority: int = 0) -> None:
        self.name, self.argv = name, argv
        self.ready = threading.Event()
        self.summary: dict | None = None
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=_scheduling(nice, cpu, fifo_priority))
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
            elif msg.get("event") == "stopped" or "counters" in msg:
                self.summary = msg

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

    def line(self, t_s: float, children: dict[str, "_Child"]) -> str:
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


@dataclass
class RealtimeResult:
    """What a real-time session observed: the recording path, the nodes' final summaries
    (counters, loop ``rate`` statistics, passivity), every STATUS and EVENTS message, and
    the children that died before the end (name → exit code)."""

    recording: Path | None
    summaries: dict[str, dict]
    statuses: list[dict]
    events: list[dict]
    died: dict[str, int]
    calibrated_now: bool


class RealtimeSession:
    """Starts the node processes of ``config`` and watches them (see the module docstring).

    ``recorder_argv(session_id, metadata_path)`` → the command line of the recorder (or
    None for no recording); ``recording_path(session_id)`` → the file it writes;
    ``calibrate(config)`` → ``(Calibration, MappingConfig)`` when the operator has no stored
    calibration (default: the routine over the bus with the exo node, operator guided by
    the printed instructions).
    """

    def __init__(self, config: SessionConfig, *, out_dir: str | Path = "sessions", bus_config=None,
                 recorder_argv=None, recording_path=None, python: str = sys.executable,
                 status_stream=sys.stderr, session_id: str | None = None, calibrate=None) -> None:
        from teleop.bus import BusConfig

        self.config = config
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.session_id = session_id or time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + f"-{os.getpid() % 100000:05d}"
        self.log_dir = self.out_dir / f"{self.session_id}.logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        user = bus_config or BusConfig()
        hub = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.bus_config = BusConfig(connect=user.connect, listen=(hub, *user.listen), mode=user.mode,
                                    multicast_scouting=user.multicast_scouting)
        self._child_bus = ["--connect", hub, "--listen", "tcp/127.0.0.1:0"]
        self._recorder_argv, self._recording_path = recorder_argv, recording_path
        self._exograsp = [python, "-m", "exograsp"]
        self.status_stream = status_stream
        self.children: dict[str, _Child] = {}
        self._calibrate = calibrate

    def _spawn(self, name: str, args: list[str]) -> _Child:
        low = ("exo", "hand")
        nice = self.config.low_level_nice if name in low else 0
        cpus = self.config.low_level_cpus
        cpu = cpus[low.index(name)] if name in low and len(cpus) == 2 else None
        fifo = {"exo": self.config.low_level_fifo_priority, "hand": self.config.low_level_fifo_priority,
                "teleop": self.config.teleop_fifo_priority}.get(name, 0)
        child = _Child(name, [*self._exograsp, *args, *self._child_bus], self.log_dir, nice=nice, cpu=cpu,
                       fifo_priority=fifo)
        self.children[name] = child
        return child

    def _wait_ready(self, names, timeout_s: float = 60.0) -> None:
        t_end = time.monotonic() + timeout_s
        for name in names:
            child = self.children[name]
            while not child.ready.wait(0.1):
                if not child.alive() or time.monotonic() > t_end:
                    raise TeleopError(f"the {name} node did not start (exit code {child.proc.poll()}); "
                                      f"see {child.log_path}")

    def _exo_args(self) -> list[str]:
        c = self.config
        args = ["node", "exo", "--driver", c.exo_driver, "--rate-hz", str(c.exo_rate_hz),
                "--passivity-publish-hz", str(c.passivity_publish_hz)]
        if c.exo_driver == "sim" and c.program:
            args += ["--program", c.program, "--seed", str(c.seed)]
        if not c.passivity:
            args.append("--no-passivity")
        if c.passivity_max_damping_nm_s_rad:
            args += ["--passivity-max-damping", ",".join(str(x) for x in c.passivity_max_damping_nm_s_rad)]
        return args

    def calibrate_over_bus(self, bus, clock):
        """The calibration routine with the exo node alone: the operator follows the printed
        instructions while a ``CalibrationCollector`` reads EXO_JOINT_STATES."""
        c = self.config
        collector = CalibrationCollector(bus, clock)
        child = self._spawn("calibration", self._exo_args())
        self._wait_ready(["calibration"])
        collector.start()
        print(f"calibration of {c.operator!r}: {collector.duration_s:.0f} s routine", file=self.status_stream)
        shown = None
        while not collector.done():
            if not child.alive():
                raise TeleopError(f"the exo node died during calibration; see {child.log_path}")
            step = collector.guide.current(clock.now_s())
            if step is not None and step is not shown:
                print(f"  {step.name}: {step.instruction}", file=self.status_stream, flush=True)
                shown = step
            time.sleep(0.05)
        child.stop()
        del self.children["calibration"]
        return collector.result(c.operator)

    def run(self, on_tick=None) -> RealtimeResult:
        """The whole session; ``on_tick(t_s, session)`` is called about every 0.1 s
        (tests use it to inject faults)."""
        from hardware.clock import WallClock
        from teleop.bus import ZenohBus

        c = self.config
        clock = WallClock()
        died: dict[str, int] = {}
        tty = hasattr(self.status_stream, "isatty") and self.status_stream.isatty()
        with ZenohBus(self.bus_config) as bus:
            board = StatusBoard(bus)
            (_, _), calibrated_now = load_or_calibrate(
                c, self._calibrate or (lambda config: self.calibrate_over_bus(bus, clock)))
            if calibrated_now:
                print(f"calibration stored: {c.calibration_path()}", file=self.status_stream)
            metadata_path = self.log_dir / "metadata.toml"
            _write_metadata_toml(metadata_path, c)
            try:
                if self._recorder_argv is not None:
                    self.children["recorder"] = _Child(
                        "recorder", [*self._recorder_argv(self.session_id, metadata_path), *self._child_bus],
                        self.log_dir)
                    time.sleep(1.0)  # let the recorder subscribe before the nodes publish
                hand = ["node", "hand", "--driver", c.hand_driver, "--rate-hz", str(c.hand_rate_hz)]
                if c.hand_driver == "sim":
                    hand += ["--object", c.object_name, "--grasp-approach", str(c.approach_s)]
                self._spawn("hand", hand)
                self._spawn("exo", self._exo_args())
                self._wait_ready(["hand", "exo"])
                teleop = ["node", "teleop", "--calibration", str(c.calibration_path()),
                          "--rate-hz", str(c.teleop.rate_hz), "--feedback-gain", str(c.teleop.feedback_gain)]
                if not c.teleop.feedback:
                    teleop.append("--no-feedback")
                if c.teleop.feedback_delay_s:
                    teleop += ["--feedback-delay-ms", str(c.teleop.feedback_delay_s * 1e3)]
                self._spawn("teleop", teleop)
                self._wait_ready(["teleop"])
                t0 = time.monotonic()
                next_line = 0.0
                while (t_s := time.monotonic() - t0) < c.duration_s:
                    if on_tick is not None:
                        on_tick(t_s, self)
                    for name, child in self.children.items():
                        if not child.alive() and name not in died:
                            died[name] = child.proc.returncode
                            print(f"\n{name} node exited (code {child.proc.returncode}) at t={t_s:.1f}s",
                                  file=self.status_stream)
                    if t_s >= next_line:
                        line = board.line(t_s, self.children)
                        print(("\r" + line) if tty else line, end="" if tty else "\n", file=self.status_stream,
                              flush=True)
                        next_line = t_s + (0.5 if tty else 2.0)
                    time.sleep(0.1)
            finally:
                for name in ("teleop", "exo", "hand", "recorder"):
                    if name in self.children:
                        self.children[name].stop()
            if tty:
                print(file=self.status_stream)
            time.sleep(0.2)
            result = RealtimeResult(
                recording=self._recording_path(self.session_id) if self._recording_path else None,
                summaries={n: ch.summary or {} for n, ch in self.children.items()},
                statuses=list(board.statuses), events=list(board.events), died=died,
                calibrated_now=calibrated_now)
        return result


def session_metadata(c: SessionConfig, calibration=None) -> dict:
    """The recording's metadata records: session settings, teleop settings, operator,
    object and (when given) the operator's ``Calibration`` ranges."""
    meta = {
        "session": {k: v for k, v in c.as_dict().items() if k != "teleop"},
        "teleop": c.teleop.as_dict(),
        "operator": {"id": c.operator},
        "object": {"name": c.object_name},
    }
    if calibration is not None:
        meta["calibration"] = {"q_min_rad": calibration.q_min_rad.tolist(), "q_max_rad": calibration.q_max_rad.tolist(),
                               "created_utc": calibration.created_utc}
    return meta


def _write_metadata_toml(path: Path, c: SessionConfig) -> None:
    """``session_metadata`` as TOML for the recorder (one table per metadata record), with
    the operator's calibration file when it exists."""
    from teleop.calibration import Calibration, toml_value

    cal = c.calibration_path()
    meta = session_metadata(c, Calibration.load(cal) if cal.exists() else None)
    meta["operator"]["calibration"] = str(cal)
    lines: list[str] = []
    for name, record in meta.items():
        lines += [f"[{name}]"] + [f"{k} = {toml_value(v)}" for k, v in record.items()
                                  if isinstance(v, (str, bool, int, float, list, tuple))] + [""]
    path.write_text("\n".join(lines))
