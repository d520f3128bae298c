"""A device node's link to the safety topics: e-stop messages in (``exograsp/safety/estop``),
safety events out (``exograsp/session/events``), and a stop broadcast when the node's own
guard latches on a fault (so the other device stops too).

Messages arrive on the bus's thread and are queued; ``poll`` applies them at the start of
the node's next cycle, so a stop acts within one low-level cycle."""

from __future__ import annotations

import logging
import threading

from teleop.bus import codec, topics
from teleop.safety import EStop


class SafetyLink:
    def __init__(self, bus, estop: EStop, clock, logger: logging.Logger) -> None:
        self.estop, self.clock = estop, clock
        self.rejects = codec.RejectCounter(logger)
        self.published: list[dict] = []
        self._queue: list[bytes] = []
        self._lock = threading.Lock()
        self._events = bus.publisher(topics.EVENTS)
        self._stop_pub = bus.publisher(topics.ESTOP)
        self._sub = bus.subscribe(topics.ESTOP, self._on_payload)

    def _on_payload(self, key: str, payload: bytes) -> None:
        with self._lock:
            self._queue.append(payload)

    def poll(self) -> None:
        """Apply the queued e-stop messages (publishing what changed)."""
        with self._lock:
            queue, self._queue = self._queue, []
        for payload in queue:
            try:
                event = self.estop.handle(codec.json_from_payload(payload), self.clock.now_s())
            except (codec.CodecError, ValueError) as exc:
                self.rejects.reject(topics.ESTOP, str(exc))
                continue
            self.publish([event] if event else [])

    def publish(self, events: list[dict]) -> None:
        """Safety events to EVENTS; a stop this node's guard raised goes to ESTOP as well."""
        for event in events:
            self.published.append(event)
            self._events.put(codec.json_payload(event, default=float))
            if event["action"] == "estop" and event.get("source") == self.estop.device:
                self._stop_pub.put(codec.json_payload({"action": "stop", "source": self.estop.device,
                                                       "reason": event.get("reason", "")}))

    def close(self) -> None:
        self._sub.close()
