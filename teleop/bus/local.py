"""The in-process bus (``LocalBus``): ``put`` calls every matching subscriber before it
returns; the same interface as ``teleop.bus.transport.ZenohBus``, for lockstep runs and tests."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

from teleop.bus.transport import Callback, _BusBase, _check_capacity, _newest_kept, _SafeCallback
from teleop.errors import BusError


def _keyexpr_matches(key_expr: str, key: str) -> bool:
    """Zenoh wildcard semantics: ``*`` one chunk, ``**`` zero or more chunks."""

    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return match(key_expr.split("/"), key.split("/"))


class LocalPublisher:
    def __init__(self, bus: LocalBus, key: str) -> None:
        self.key, self._bus, self.count = key, bus, 0

    def put(self, payload: bytes) -> None:
        self._bus._deliver(self.key, bytes(payload))
        self.count += 1

    def close(self) -> None:
        pass


class LocalSubscription:
    def __init__(self, bus: LocalBus, entry) -> None:
        self._bus, self._entry = bus, entry

    def close(self) -> None:
        self._bus._unsubscribe(self._entry)


class LocalMailbox:
    """Newest ``capacity`` payloads put on a ``LocalBus`` since the last ``drain()``."""

    def __init__(self, capacity: int) -> None:
        self._waiting: deque[tuple[str, bytes]] = deque(maxlen=capacity)
        self.subscription: LocalSubscription | None = None

    def __call__(self, key: str, payload: bytes) -> None:
        self._waiting.append((key, payload))

    def drain(self, keep: Callable[[int], int] | None = None) -> list[tuple[str, bytes]]:
        """Take every waiting payload; return the newest ``keep(n)`` of the ``n`` taken (all
        without ``keep``), oldest first."""
        out = list(self._waiting)
        self._waiting.clear()
        return _newest_kept(out, keep)

    def close(self) -> None:
        if self.subscription is not None:
            self.subscription.close()


class LocalBus(_BusBase):
    """In-process bus: ``put`` calls every matching subscriber before it returns, in
    subscription order (deterministic; used by lockstep runs and tests)."""

    def __init__(self) -> None:
        super().__init__()
        self._subs: list[tuple[str, _SafeCallback]] = []
        #: key -> its subscribers, matched once per key (cleared when subscriptions change)
        self._routes: dict[str, list[_SafeCallback]] = {}
        self._lock = threading.Lock()

    def publisher(self, key: str, *, lossless: bool = False) -> LocalPublisher:  # in-process: never drops
        self._check_open()
        if any(c in key for c in "*$?#"):
            raise BusError(f"cannot publish on a key expression with wildcards: {key!r}")
        if any(not c for c in key.split("/")):
            raise BusError(f"invalid key {key!r}: no empty chunks, no leading or trailing '/'")
        return LocalPublisher(self, key)

    def subscribe(self, key_expr: str, callback: Callback) -> LocalSubscription:
        self._check_open()
        chunks = key_expr.split("/")
        if any(not c or ("*" in c and c not in ("*", "**")) or "$" in c for c in chunks):
            raise BusError(f"LocalBus: invalid key expression {key_expr!r}: use '/'-separated chunks, "
                           "'*' for one whole chunk and '**' for any number of chunks")
        entry = (key_expr, _SafeCallback(self, key_expr, callback))
        with self._lock:
            self._subs.append(entry)
            self._routes.clear()
        return LocalSubscription(self, entry)

    def mailbox(self, key_expr: str, capacity: int) -> LocalMailbox:
        _check_capacity(capacity)
        box = LocalMailbox(capacity)
        box.subscription = self.subscribe(key_expr, box)
        return box

    def _unsubscribe(self, entry) -> None:
        with self._lock:
            if entry in self._subs:
                self._subs.remove(entry)
                self._routes.clear()

    def _deliver(self, key: str, payload: bytes) -> None:
        self._check_open()
        with self._lock:
            targets = self._routes.get(key)
            if targets is None:
                targets = self._routes[key] = [cb for expr, cb in self._subs if _keyexpr_matches(expr, key)]
        for cb in targets:
            cb(key, payload)

    def close(self) -> None:
        self._closed = True
        with self._lock:
            self._subs.clear()
            self._routes.clear()
