"""The operator's keys → session events on ``exograsp/session/events``.

=====  ===========================================================
key    event
=====  ===========================================================
s      ``episode_start`` (next episode number, the current label)
m      ``stable_grasp`` (mark the instant of a stable grasp)
e      ``episode_stop`` with outcome ``success``
f      ``episode_stop`` with outcome ``failure``
d      ``discard`` the current (or last) episode
r      ``redo``: discard this attempt, then ``episode_start`` again
x      **e-stop**: ``{"action": "stop"}`` on ``exograsp/safety/estop`` (the hand freezes,
       the exo torques go to zero, latched) and an ``estop`` event
z      ``{"action": "reset"}`` on ``exograsp/safety/estop``: release the e-stop, ``estop_reset``
=====  ===========================================================

``KeyEvents`` maps keys to events and publishes them (pure: testable without a terminal);
``read_keys`` reads single key presses from a terminal (cbreak mode, restored on exit) or
any file descriptor until ``stop`` is set.
"""

from __future__ import annotations

import os
import select
import sys
import threading
from typing import Callable
from teleop.bus import codec, topics

KEY_HELP = ("s=start  m=mark stable grasp  e=end (success)  f=end (failure)  d=discard  r=redo  "
            "x=E-STOP  z=reset e-stop")


class KeyEvents:
    """Publishes one event per key. ``label``: the Feix taxonomy label of the next episodes
    (change it with ``set_label``); ``clock.now_s()`` stamps every event."""

    def __init__(self, bus, clock, label: str = "", first_episode: int = 0) -> None:
        self._codec = codec
        self._publisher = bus.publisher(topics.EVENTS)
        self._estop = bus.publisher(topics.ESTOP)
        self._clock = clock
        self.label = label
        self.episode = first_episode - 1  # number of the current episode
        self.open = False
        self.published: list[dict] = []

    def set_label(self, label: str) -> None:
        self.label = label

    def _publish(self, kind: str, **fields) -> dict:
        codec = self._codec
        event = {"kind": kind, "stamp_s": self._clock.now_s(), "episode": self.episode, **fields}
        self._publisher.put(codec.json_payload(event))
        self.published.append(event)
        return event

    def _start(self) -> dict:
        self.episode += 1
        self.open = True
        return self._publish("episode_start", label=self.label)

    def handle_key(self, key: str) -> list[dict]:
        """The events published for ``key`` (``[]`` for keys without a meaning)."""
        key = key.lower()
        if key == "s":
            return [self._start()]
        if key == "m":
            return [self._publish("stable_grasp", label=self.label)]
        if key in ("e", "f"):
            self.open = False
            return [self._publish("episode_stop", outcome="success" if key == "e" else "failure", label=self.label)]
        if key == "d":
            self.open = False
            return [self._publish("discard")]
        if key == "r":
            return [self._publish("redo"), self._start()]
        if key in ("x", "z"):
            action = "stop" if key == "x" else "reset"
            self._estop.put(self._codec.json_payload({"action": action, "source": "key", "reason": "operator key"}))
            return [self._publish("estop" if key == "x" else "estop_reset", source="key")]
        return []


def read_keys(
    handle: Callable[[str], object],
    stop: threading.Event,
    fd: int | None = None,
    poll_s: float = 0.1,
) -> None:
    """Call ``handle(char)`` for each key read from ``fd`` (default stdin) until ``stop`` is
    set or the input ends. A terminal is put in cbreak mode (no Enter needed) meanwhile."""
    fd = sys.stdin.fileno() if fd is None else fd
    restore = None
    if os.isatty(fd):
        import termios
        import tty

        restore = termios.tcgetattr(fd)
        tty.setcbreak(fd)
    try:
        while not stop.is_set():
            ready, _, _ = select.select([fd], [], [], poll_s)
            if not ready:
                continue
            data = os.read(fd, 64)
            if not data:
                return
            for char in data.decode(errors="ignore"):
                handle(char)
    finally:
        if restore is not None:
            import termios

            termios.tcsetattr(fd, termios.TCSADRAIN, restore)
