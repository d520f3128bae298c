"""A teleoperation session from its ``SessionSpec``: the operator's calibration, the
recording's metadata, and the real-time orchestration of the node processes.

Real time (``RealtimeSession``)::

    exograsp record ...                    ┐  separate processes, one Zenoh mesh on loopback
    exograsp node hand   --spec OUT/<id>.spec.toml  │  (or the spec's bus endpoints); this process
    exograsp node exo    --spec OUT/<id>.spec.toml  │  watches STATUS, PASSIVITY and EVENTS and
    exograsp node teleop --spec OUT/<id>.spec.toml  ┘  prints one status line

Start-up, without sleeps (``teleop.bus.handshake``): the recorder, hand and exo start and
report READY (the nodes with the configs they built); once the recorder reports that it
hears a node, the session acknowledges the node and the node starts its loop; then the
teleop node the same way; then the operator (``{"start_operator": true}``). Everything a
node publishes therefore reaches the recorder, the first episode included.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from exograsp.paths import calibration_path, session_paths
from exograsp.processes import Child, StatusBoard, free_tcp_port
from exograsp.spec import SessionSpec
from exograsp.supervisor import Supervisor
from exograsp.spec_io import spec_to_toml, write_spec
from hardware.clock import WallClock
from sim_backend.svh_model import urdf_path
from teleop.bus import ZenohBus
from teleop.bus.handshake import ReadyBoard
from teleop.calibration import Calibration, toml_value
from teleop.errors import TeleopError
from teleop.mapping import MappingConfig
from exograsp.operator_calibration import CalibrationCollector, load_calibration, save_calibration

log = logging.getLogger(__name__)

def load_or_calibrate(spec: SessionSpec, calibrate):
    """``((Calibration, MappingConfig), calibrated_now)``: the operator's stored calibration,
    or ``calibrate(spec)``'s result, stored first."""
    path = calibration_path(spec)
    if path.exists():
        log.info("using the stored calibration of %r: %s", spec.operator.id, path)
        return load_calibration(path), False
    if calibrate is None:
        raise TeleopError(f"operator {spec.operator.id!r} has no calibration at {path} and no calibration "
                          "routine was given: run a session that calibrates, or copy the file there")
    log.info("no calibration for %r at %s: running the calibration routine", spec.operator.id, path)
    calibration, mapping_config = calibrate(spec)
    save_calibration(path, calibration, mapping_config)
    return (calibration, mapping_config), True


def prepare(spec: SessionSpec, calibrate=None) -> tuple[SessionSpec, Calibration, bool]:
    """``(effective spec, Calibration, calibrated_now)``: the operator's thumb fit
    (``thumb_coefficients``, ``thumb_offset`` of the calibration file) replaces the
    spec's mapping defaults; values the spec gives otherwise are kept."""
    (calibration, fitted), calibrated_now = load_or_calibrate(spec, calibrate)
    mapping, default = spec.teleop.mapping, MappingConfig()
    fit = {k: getattr(fitted, k) for k in ("thumb_coefficients", "thumb_offset")
           if getattr(mapping, k) == getattr(default, k)}
    if fit:
        spec = replace(spec, teleop=replace(spec.teleop, mapping=replace(mapping, **fit)))
    return spec, calibration, calibrated_now


def session_metadata(spec: SessionSpec, calibration: Calibration | None = None) -> dict:
    """The recording's metadata records: ``exograsp.spec`` (``toml``: the whole effective
    spec), ``session``, ``teleop`` (the node's settings), ``operator``, ``object`` (name and
    the parameters that made it) and, when given, the ``calibration`` ranges."""
    o = spec.scenario.object
    meta = {
        "exograsp.spec": {"toml": spec_to_toml(spec)},
        "session": {"duration_s": spec.session.duration_s, "seed": spec.session.seed,
                    "program": spec.scenario.program, "hand_driver": spec.hand.driver,
                    "exo_driver": spec.exo.driver},
        "teleop": {f.name: getattr(spec.teleop, f.name) for f in dataclasses.fields(spec.teleop)
                   if not dataclasses.is_dataclass(getattr(spec.teleop, f.name))},
        "operator": {"id": spec.operator.id, "calibration": str(calibration_path(spec))},
        "object": {"name": o.name, **o.params()},
    }
    if calibration is not None:
        meta["calibration"] = {"q_min_rad": calibration.q_min_rad.tolist(), "q_max_rad": calibration.q_max_rad.tolist(),
                               "created_utc": calibration.created_utc}
    return meta


def write_metadata_toml(path: Path, meta: dict) -> Path:
    """``session_metadata`` as TOML for ``exograsp record --metadata`` (one table each)."""
    lines: list[str] = []
    for name, record in meta.items():
        lines += [f'["{name}"]'] + [f"{k} = {toml_value(v)}" for k, v in record.items()] + [""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


@dataclass
class RealtimeResult:
    """What a real-time session observed: the recording and spec paths, the nodes' final
    summaries (counters, loop ``rate`` statistics, passivity), their READY messages (with
    the ``configs`` each built), every STATUS and EVENTS message, and the children that
    died before the end (name → exit code of the first death; ``restarts``: name →
    ``{"deaths", "restarts", "down"}``, see ``exograsp.supervisor``)."""

    recording: Path | None
    spec_path: Path
    summaries: dict[str, dict]
    ready: dict[str, dict]
    statuses: list[dict]
    events: list[dict]
    died: dict[str, int]
    calibrated_now: bool
    restarts: dict[str, dict] = dataclasses.field(default_factory=dict)


def teleop_in_exo(spec: SessionSpec) -> bool:
    """The teleop node runs in the exo node's process and loop (``process.teleop_in``)."""
    where = spec.process.teleop_in
    return where == "exo" or (where == "auto" and spec.teleop.rate_hz >= spec.exo.rate_hz)


def _summaries(children: dict[str, Child]) -> dict[str, dict]:
    """Each node's final summary by node name (a process may run two nodes), ``{}`` for a
    child that printed none."""
    out: dict[str, dict] = {}
    for name, child in children.items():
        out.update(child.summaries or {name: child.summary or {}})
    return out


class RealtimeSession:
    """Starts the processes of ``spec`` and watches them (see the module docstring).
    ``calibrate(spec)`` → ``(Calibration, MappingConfig)`` when the operator has no stored
    calibration (default: the routine over the bus with the exo node, the operator guided
    by the printed instructions)."""

    def __init__(self, spec: SessionSpec, *, out_dir: str | Path = "sessions", session_id: str,
                 python: str = sys.executable, status_stream=sys.stderr, calibrate=None,
                 view_args: list[str] | None = None) -> None:
        self.spec = spec
        self.session_id = session_id
        self.paths = session_paths(out_dir, session_id)
        self.paths.logs.mkdir(parents=True, exist_ok=True)
        user, hub = spec.bus, f"tcp/127.0.0.1:{free_tcp_port()}"
        self.bus_config = replace(user, listen=(hub, *user.listen))
        self._hub = hub
        self._child_sets = ["--set", f"bus.connect={toml_value([hub])}", "--set", 'bus.listen=["tcp/127.0.0.1:0"]']
        self._exograsp = [python, "-m", "exograsp"]
        self.status_stream = status_stream
        self.children: dict[str, Child] = {}
        self._calibrate = calibrate
        self._view_args = view_args  # 'exograsp view' options (--save FILE / --serve / none: spawn)

    def _spawn(self, name: str, spec_path: Path, argv: list[str] | None = None) -> Child:
        p, low = self.spec.process, ("exo", "hand")
        cpu = p.low_level_cpus[low.index(name)] if name in low and len(p.low_level_cpus) == 2 else None
        argv = argv or [*self._exograsp, "node", "exo" if name == "calibration" else name, "--spec", str(spec_path),
                        "--wait-ack", *self._child_sets, *(["--with-teleop"] if "teleop" in self.hosted(name)[1:] else []),
                        *self._loop_fifo_args(name)]
        child = Child(name, argv, self.paths.logs, nice=p.low_level_nice if name in low else 0, cpu=cpu)
        self.children[name] = child
        return child

    def respawn(self, name: str) -> Child:
        """Start node ``name`` again as it was started (its log so far kept as
        ``<name>.<n>.log``); it waits for its acknowledgement (``exograsp.supervisor``)."""
        old = self.children[name]
        old.stop()  # already dead: closes its log
        n = sum(1 for _ in self.paths.logs.glob(f"{name}.*.log")) + 1
        old.log_path.rename(old.log_path.with_name(f"{name}.{n}.log"))
        return self._spawn(name, self.paths.spec, argv=old.argv)

    def _loop_fifo_args(self, name: str) -> list[str]:
        """``--loop-fifo-priority N`` for node process ``name`` (the spec's ``process.*_fifo_priority``;
        none for the calibration run): its loop thread goes real-time once the node is built."""
        p = self.spec.process
        fifo = {"exo": p.low_level_fifo_priority, "hand": p.low_level_fifo_priority,
                "teleop": p.teleop_fifo_priority}.get(name, 0)
        return ["--loop-fifo-priority", str(fifo)] if fifo > 0 else []

    def rejoin_command(self, name: str) -> str:
        """The command line that starts node ``name`` by hand so that it rejoins this session."""
        return " ".join([f"exograsp node {name} --spec {self.paths.spec} --connect {self._hub}",
                         *self._loop_fifo_args(name)])

    def host(self, name: str) -> str:
        """The child process that runs node ``name``: the teleop node runs in the exo's
        process and loop when ``process.teleop_in`` is "exo" (or "auto" with the teleop node
        at the exo's rate); every other node in its own."""
        return "exo" if name == "teleop" and teleop_in_exo(self.spec) else name

    def hosted(self, child: str) -> list[str]:
        """The nodes child process ``child`` runs: itself, and the teleop node in the exo's."""
        return [child, *(["teleop"] if child != "teleop" and self.host("teleop") == child else [])]

    def _wait(self, board: ReadyBoard, what: str, predicate, children) -> None:
        """Block until ``predicate(board.ready)``; a dead child or the timeout is an error."""
        t_end = time.monotonic() + self.spec.process.ready_timeout_s
        while not board.wait_for(predicate, 0.1):
            for child in children:
                if not child.alive():
                    raise TeleopError(f"the {child.name} process exited (code {child.proc.poll()}) before {what}; "
                                      f"see {child.log_path}")
            if time.monotonic() > t_end:
                raise TeleopError(f"timed out after {self.spec.process.ready_timeout_s} s waiting for {what}; "
                                  f"see the logs in {self.paths.logs}")

    def _start(self, board: ReadyBoard, names: list[str], spec_path: Path) -> None:
        """Start the nodes ``names``; acknowledge them (they then start their loops) once they
        are ready and the recorder, if any, hears them: nothing they publish is lost."""
        started = [self._spawn(n, spec_path) if self.host(n) == n else self.children[self.host(n)] for n in names]
        self._wait(board, f"{', '.join(names)} ready", lambda r: all(n in r for n in names), started)
        if "recorder" in self.children:
            self._wait(board, f"the recorder hearing {', '.join(names)}",
                       lambda r: set(names) <= set(r.get("recorder", {}).get("heard", ())),
                       [*started, self.children["recorder"]])
        board.ack(names)

    def calibrate_over_bus(self, bus, clock, board: ReadyBoard):
        """The calibration routine with the exo node alone: the operator follows the printed
        instructions while a ``CalibrationCollector`` reads EXO_JOINT_STATES."""
        spec_path = write_spec(self.spec, self.paths.logs / "calibration.spec.toml")
        collector = CalibrationCollector(bus, clock, self.spec.teleop.calibration)
        child = self._spawn("calibration", spec_path)
        self._wait(board, "the exo node ready for calibration", lambda r: "exo" in r, [child])
        board.ack(["exo"])
        collector.start()
        print(f"calibration of {self.spec.operator.id!r}: {collector.duration_s:.0f} s routine", file=self.status_stream)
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
        del board.ready["exo"]
        return collector.result(self.spec.operator.id)

    def _start_operator(self, board: ReadyBoard) -> None:
        """Send ``start_operator`` until the exo node answers (a real exo has no operator)."""
        if self.spec.exo.driver != "sim":
            return
        board.command(start_operator=True)
        self._wait(board, "the operator started", lambda r: "operator" in r, [self.children["exo"]])

    def run(self, on_tick=None) -> RealtimeResult:
        """The whole session; ``on_tick(t_s, session)`` is called about every 0.1 s
        (tests use it to inject faults)."""
        clock = WallClock()
        tty = hasattr(self.status_stream, "isatty") and self.status_stream.isatty()
        with ZenohBus(self.bus_config) as bus:
            board, ready = StatusBoard(bus), ReadyBoard(bus)
            spec, calibration, calibrated_now = prepare(
                self.spec, self._calibrate or (lambda s: self.calibrate_over_bus(bus, clock, ready)))
            if calibrated_now:
                print(f"calibration stored: {calibration_path(spec)}", file=self.status_stream)
            spec_path = write_spec(spec, self.paths.spec)
            try:
                if spec.recorder.enabled:
                    meta = write_metadata_toml(self.paths.metadata, session_metadata(spec, calibration))
                    argv = [*self._exograsp, "record", "--out", str(self.paths.recording.parent),
                            "--session-id", self.session_id, "--metadata", str(meta),
                            "--connect", self._hub, "--listen", "tcp/127.0.0.1:0"]
                    if spec.recorder.attach_urdf:
                        argv += ["--urdf", str(urdf_path())]
                    self.children["recorder"] = Child("recorder", argv, self.paths.logs,
                                                      nice=spec.process.recorder_nice)
                if self._view_args is not None:  # a plain subscriber: waited for only at start
                    meta = write_metadata_toml(self.paths.metadata, session_metadata(spec, calibration))
                    self.children["view"] = Child("view", [*self._exograsp, "view", *self._view_args, "--metadata",
                                                           str(meta), "--connect", self._hub, "--listen",
                                                           "tcp/127.0.0.1:0"], self.paths.logs,
                                                  nice=spec.process.recorder_nice)  # niced like the recorder
                    view = self.children["view"]
                    self._wait(ready, "the live view subscribed", lambda r: view.ready.is_set(), [view])
                self._start(ready, ["hand", "exo"], spec_path)
                self._start(ready, ["teleop"], spec_path)
                if spec.recorder.enabled:
                    ready.ack(["recorder"])
                self._start_operator(ready)
                supervisor = Supervisor(self, bus, ready, spec.process.max_restarts, self.status_stream,
                                        sim_exo=spec.exo.driver == "sim")
                t0 = time.monotonic()
                next_line = 0.0
                while (t_s := time.monotonic() - t0) < spec.session.duration_s:
                    if on_tick is not None:
                        on_tick(t_s, self)
                    supervisor.check(t_s)
                    if t_s >= next_line:
                        line = board.line(t_s, self.children)
                        print(("\r" + line) if tty else line, end="" if tty else "\n", file=self.status_stream,
                              flush=True)
                        next_line = t_s + (0.5 if tty else 2.0)
                    time.sleep(0.1)
            finally:
                for name in ("teleop", "exo", "hand", "recorder", "view"):
                    if name in self.children:
                        self.children[name].stop()
            if tty:
                print(file=self.status_stream)
            result = RealtimeResult(
                recording=self.paths.recording if spec.recorder.enabled else None, spec_path=spec_path,
                summaries=_summaries(self.children), ready=dict(ready.ready),
                statuses=list(board.statuses), events=list(board.events), died=supervisor.died,
                calibrated_now=calibrated_now, restarts=supervisor.summary())
        return result

