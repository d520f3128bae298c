"""What the device emulators share: a thread, faults on demand, going silent.

A subclass sets ``FAULTS`` (the fault kinds it knows) and ``DEVICE`` (its name in
errors), implements ``_run`` (its loop, until ``_stop`` is set) and ``close``, and calls
``_take_fault()`` where a fault may strike: it returns the first kind with injections
left (and uses one up), or None.
"""

from __future__ import annotations

import threading
from collections import Counter


class EmulatorThread:
    FAULTS: tuple[str, ...] = ()
    DEVICE = "device"

    def __init__(self) -> None:
        self.faults: Counter = Counter()
        self._silent = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{self.DEVICE} emulator", daemon=True)

    def _run(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def start(self):
        if not self._thread.is_alive() and not self._stop.is_set():
            self._thread.start()
        return self

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def inject(self, kind: str, count: int = 1) -> None:
        """Apply fault ``kind`` to the next ``count`` replies (or samples)."""
        if kind not in self.FAULTS:
            raise ValueError(f"unknown {self.DEVICE} fault {kind!r}; valid: {', '.join(self.FAULTS)}")
        with self._lock:
            self.faults[kind] += count

    def _take_fault(self) -> str | None:
        with self._lock:
            kind = next((k for k in self.FAULTS if self.faults[k] > 0), None)
            if kind:
                self.faults[kind] -= 1
        return kind

    def stop_answering(self) -> None:
        self._silent = True

    def resume(self) -> None:
        self._silent = False

    def _join(self) -> None:
        """Stop the thread (from another thread) and wait for it."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
