"""A real-time session's node processes that die are restarted and rejoin (``Supervisor``).

Policy (``process.max_restarts``, default 3): a node process (hand, exo, teleop) that exits
before the session's end is restarted at once, with the same command line and scheduling,
at most ``max_restarts`` times per node per session; past that it stays down and the
session goes on without it (the teleop node's watchdogs hold the hand and zero the
feedback, as for any silent node). A node started again by the user (``exograsp node NAME
--spec OUT/<id>.spec.toml``) rejoins the same way. The recorder and the live view are not
restarted (a new recorder would start a new file): their death is reported.

Rejoining uses the start-up handshake: the new process reports READY and waits for its
acknowledgement, which the supervisor sends once that READY reaches the session (and, for
a sim exo, ``start_operator`` again: the virtual operator starts its program anew).

Every death and every return is one event on EVENTS, recorded with the session::

    {"kind": "node_down", "node": "exo", "exit_code": -9, "restarting": true, "stamp_s": ...}
    {"kind": "node_up", "node": "exo", "restart": 1, "down_s": 2.41, "stamp_s": ...}

(the recorder also stores the silence of the node's topics as a gap, ``exograsp.gaps``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from teleop.bus import codec, topics

log = logging.getLogger(__name__)

#: The children a supervisor restarts (the recorder and the view are only reported).
RESTARTABLE = ("hand", "exo", "teleop")


@dataclass
class NodeRecord:
    """One node's history: ``deaths`` (exit codes), ``restarts`` made, and, while it is
    down (dead, or restarted and not READY yet), since when (``down_since_s``, monotonic)."""

    deaths: list[int] = field(default_factory=list)
    restarts: int = 0
    down_since_s: float | None = None
    counted: object = None  # the dead process already counted


class Supervisor:
    """Watches ``session.children`` (call ``check()`` about every 0.1 s); restarts a dead
    node through ``session.respawn(name)`` within the ``max_restarts`` budget and
    acknowledges it when its READY arrives on ``ready`` (a ``ReadyBoard``)."""

    def __init__(self, session, bus, ready, max_restarts: int, status_stream=None, sim_exo: bool = False) -> None:
        self.session, self.ready, self.max_restarts = session, ready, int(max_restarts)
        self.status_stream, self.sim_exo = status_stream, sim_exo
        self.nodes: dict[str, NodeRecord] = {}
        self._events = bus.publisher(topics.EVENTS)

    @property
    def died(self) -> dict[str, int]:
        """name → exit code of its first death (every child that died at least once)."""
        return {n: r.deaths[0] for n, r in self.nodes.items() if r.deaths}

    def summary(self) -> dict[str, dict]:
        return {n: {"deaths": list(r.deaths), "restarts": r.restarts, "down": r.down_since_s is not None}
                for n, r in self.nodes.items() if r.deaths}

    def check(self, t_s: float) -> None:
        """One look at every child: report and restart the dead, acknowledge the returned."""
        for name, child in list(self.session.children.items()):
            record = self.nodes.setdefault(name, NodeRecord())
            if record.counted is not child and not child.alive():
                record.counted = child
                self._down(name, child.proc.returncode, record, t_s)
            if record.down_since_s is not None and all(n in self.ready.ready for n in self._hosted(name)):
                self._up(name, record, t_s)

    def _hosted(self, name: str) -> list[str]:
        """The nodes child process ``name`` runs (the exo's may run the teleop node too)."""
        hosted = getattr(self.session, "hosted", None)
        return hosted(name) if hosted is not None else [name]

    def _say(self, text: str) -> None:
        log.warning(text)
        if self.status_stream is not None:
            print(f"\n{text}", file=self.status_stream, flush=True)

    def _publish(self, **event) -> None:
        self._events.put(codec.json_payload({**event, "source": "session", "stamp_s": round(time.perf_counter(), 6)}))

    def _down(self, name: str, code: int, record: NodeRecord, t_s: float) -> None:
        record.deaths.append(code)
        if record.down_since_s is None:  # (a restarted process that dies before READY: still down)
            record.down_since_s = time.monotonic()
        restarting = name in RESTARTABLE and record.restarts < self.max_restarts
        for n in self._hosted(name):
            self.ready.ready.pop(n, None)  # its next READY is the new process's
        if name == "exo":
            self.ready.ready.pop("operator", None)
        self._publish(kind="node_down", node=name, exit_code=code, restarting=restarting)
        how = (f"restarting it ({record.restarts + 1} of {self.max_restarts})" if restarting else
               f"not restarted (restarts used: {record.restarts} of {self.max_restarts}); start it again "
               f"with '{self.session.rejoin_command(name)}' to rejoin"
               if name in RESTARTABLE else "not restarted")
        self._say(f"{name} node exited (code {code}) at t={t_s:.1f}s: {how}")
        if restarting:
            record.restarts += 1
            self.session.respawn(name)

    def _up(self, name: str, record: NodeRecord, t_s: float) -> None:
        self.ready.ack(self._hosted(name))
        if name == "exo" and self.sim_exo:
            self.ready.command(start_operator=True)
        down_s = time.monotonic() - record.down_since_s
        record.down_since_s = None
        self._publish(kind="node_up", node=name, restart=record.restarts, down_s=round(down_s, 3))
        self._say(f"{name} node is back at t={t_s:.1f}s after {down_s:.1f} s down")
