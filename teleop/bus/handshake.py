"""The start-up handshake of a session, on the bus (no sleeps).

A node process or the recorder, once built and subscribed, repeats one READY message::

    {"node": "exo", "event": "ready", "configs": {...}, "seen": {topic: count, ...}}

every ``period_s`` until the session answers ``{"ack": ["exo", ...]}`` on CONTROL. Repeating
covers a message put before the Zenoh link to the session exists; ``seen`` lets the
recorder prove that data of the other nodes reaches it. The session's side is
``ReadyBoard``: the newest READY of each node, and ``ack``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from teleop.bus import codec, topics


class Announcer:
    """Publishes ``{"node": name, "event": "ready", **extra()}`` on READY every ``period_s``
    (from a daemon thread) until CONTROL acknowledges ``name`` or ``close()``."""

    def __init__(self, bus, name: str, extra: Callable[[], dict] = dict, period_s: float = 0.1) -> None:
        self.name, self._extra, self.period_s = name, extra, period_s
        self.acked = threading.Event()
        self._stop = threading.Event()
        self._pub = bus.publisher(topics.READY)
        self._sub = bus.subscribe(topics.CONTROL, self._on_control)
        self._thread = threading.Thread(target=self._run, name=f"{name}-ready", daemon=True)
        self._thread.start()

    def _on_control(self, key: str, payload: bytes) -> None:
        msg = codec.json_from_payload(payload)
        if isinstance(msg, dict) and self.name in msg.get("ack", ()):
            self.acked.set()

    def _run(self) -> None:
        while not (self.acked.is_set() or self._stop.is_set()):
            self._pub.put(codec.json_payload({"node": self.name, "event": "ready", **self._extra()}, default=float))
            self._stop.wait(self.period_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sub.close()


class ReadyBoard:
    """The session's side: ``ready[name]`` is the newest READY message of each node;
    ``ack(names)`` tells them to stop repeating; ``command(**msg)`` sends one CONTROL."""

    def __init__(self, bus) -> None:
        self.ready: dict[str, dict] = {}
        self.changed = threading.Condition()
        self._pub = bus.publisher(topics.CONTROL)
        self._sub = bus.subscribe(topics.READY, self._on_ready)

    def _on_ready(self, key: str, payload: bytes) -> None:
        msg = codec.json_from_payload(payload)
        if isinstance(msg, dict) and isinstance(msg.get("node"), str):
            with self.changed:
                self.ready[msg["node"]] = msg
                self.changed.notify_all()

    def wait_for(self, predicate: Callable[[dict], bool], timeout_s: float) -> bool:
        """Block until ``predicate(ready)`` holds (True) or ``timeout_s`` passed (False)."""
        with self.changed:
            return self.changed.wait_for(lambda: predicate(self.ready), timeout_s)

    def ack(self, names) -> None:
        self.command(ack=sorted(names))

    def command(self, **msg) -> None:
        self._pub.put(codec.json_payload(msg))

    def close(self) -> None:
        self._sub.close()
