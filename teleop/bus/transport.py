"""The bus: Zenoh across processes (``ZenohBus``) or in-process and synchronous (``LocalBus``,
in ``teleop.bus.local``).

Both have one interface, so nodes never know which one they run on::

    with ZenohBus(BusConfig(listen=("tcp/127.0.0.1:7447",))) as bus:
        pub = bus.publisher(topics.HAND_COMMANDS)     # QoS from teleop.bus.topics
        pub.put(codec.encode(codec.JOINT_STATE, msg))
        bus.subscribe("exograsp/hand/**", lambda key, payload: ...)

Callbacks get ``(key: str, payload: bytes)``. They must be short; an exception in a callback
never reaches Zenoh (or the publisher, on a ``LocalBus``): it is caught, counted in
``callback_errors`` and logged.

A loop that polls instead takes a mailbox: ``bus.mailbox(key_expr, capacity)`` keeps the newest
``capacity`` samples (older ones are dropped) and ``drain()`` hands them over, oldest first.
On Zenoh the samples wait in a ring buffer on the transport's side: no Python runs per
sample, so a flood of messages costs the polling loop only what it drains. ``ZenohBus.fifo``
keeps every sample instead (Zenoh's FIFO channel) until ``take``n: the recorder's intake.

Zenoh default (no endpoints given): peer mode, multicast scouting off, *rendezvous* on
``BusConfig.rendezvous`` (``tcp/127.0.0.1:7447``): the first process listens there, later
ones connect to it and listen on a free loopback port; gossip scouting then links every
peer to every other, so the mesh survives the first one leaving.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from teleop.bus import topics
from teleop.bus.codec import RejectCounter
from teleop.errors import BusError

log = logging.getLogger(__name__)

Callback = Callable[[str, bytes], None]
MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class BusConfig:
    """Zenoh session settings.

    ``connect`` / ``listen``: Zenoh endpoints (``tcp/127.0.0.1:7447``, ``tcp/[::1]:7447``,
    ``udp/...``); ``mode``: ``peer`` (default), ``client`` (through a router only) or
    ``router``; ``multicast_scouting``: discover peers by UDP multicast (off by default: it
    reaches other machines on the LAN); ``rendezvous``: the loopback endpoint used when
    neither ``connect`` nor ``listen`` is given ("" disables the rendezvous); ``secure``: the
    folder of a secured deployment (``exograsp secure init DIR``): the session then loads
    ``DIR/<identity>.json5`` as it is (credentials, access control; ``connect``/``listen``,
    when given, replace its endpoints); ``identity``: which one (each command sets its own:
    the node's name, ``recorder`` for ``record``; default ``monitor``).
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str = "peer"
    multicast_scouting: bool = False
    rendezvous: str = "tcp/127.0.0.1:7447"
    secure: str = ""
    identity: str = ""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise BusError(f"bus mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for e in (*self.connect, *self.listen):
            if "/" not in e:
                raise BusError(f"Zenoh endpoint {e!r} needs a protocol, e.g. tcp/127.0.0.1:7447")
        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "listen", tuple(self.listen))

    def secure_file(self) -> Path:
        """``secure/<identity>.json5``; ``BusError`` naming the fix when it is missing."""
        path = Path(self.secure) / f"{self.identity or 'monitor'}.json5"
        if not path.is_file():
            raise BusError(f"bus.secure {self.secure}: no {path.name} there; create the deployment with "
                           f"'exograsp secure init {self.secure}'")
        return path

    def zenoh_config(self, connect=None, listen=None, stamp_arrivals: bool = False):
        """The ``zenoh.Config`` of these settings (``connect``/``listen`` override them);
        ``stamp_arrivals``: Zenoh's timestamping on (``ZenohBus``)."""
        conf = self._secure_config(connect, listen) if self.secure else self._plain_config(connect, listen)
        if stamp_arrivals:
            conf.insert_json5("timestamping/enabled", "true")
        return conf

    def _secure_config(self, connect, listen):
        import zenoh

        path = self.secure_file()
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise BusError(f"cannot load the secured configuration {path}: {exc}") from None
        for key, endpoints in (("connect", connect or self.connect), ("listen", listen or self.listen)):
            if endpoints:
                conf.insert_json5(f"{key}/endpoints", json.dumps(list(endpoints)))
        return conf

    def _plain_config(self, connect, listen):
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect if connect is None else connect)))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen if listen is None else listen)))
        return conf


class _SafeCallback:
    """Calls ``callback(key, payload)``; exceptions are counted and logged, never raised."""

    def __init__(self, bus, key_expr: str, callback: Callback) -> None:
        self._bus, self._key_expr, self._callback = bus, key_expr, callback

    def __call__(self, key: str, payload: bytes) -> None:
        try:
            self._callback(key, payload)
        except Exception as exc:  # a subscriber bug must not kill the transport thread
            self._bus.callback_errors.reject(
                key, f"subscriber of {self._key_expr!r} raised {type(exc).__name__}: {exc}")


class _BusBase:
    def __init__(self) -> None:
        self.callback_errors = RejectCounter(logging.getLogger("teleop.bus.callback"))
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise BusError(f"{type(self).__name__} is closed; open a new one")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_capacity(capacity: int) -> None:
    if not (isinstance(capacity, int) and capacity >= 1):
        raise BusError(f"a mailbox holds at least one sample; got capacity={capacity!r}")


def _newest_kept(items: list, keep: Callable[[int], int] | None) -> list:
    """The newest ``keep(n)`` of the ``n`` ``items`` (all without ``keep``; ``keep`` is not
    called when there are none), oldest first."""
    if keep is None or not items:
        return items
    return items[len(items) - keep(len(items)):]


# ---------------------------------------------------------------------------- Zenoh


class ZenohPublisher:
    """A declared Zenoh publisher; ``put`` sends one payload, ``count`` counts the puts, ``qos``
    is what it was declared with (``teleop.bus.topics.qos`` keys)."""

    def __init__(self, key: str, publisher, qos: dict | None = None) -> None:
        self.key, self._pub, self.count, self.qos = key, publisher, 0, dict(qos or {})

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)
        self.count += 1

    def close(self) -> None:
        self._pub.undeclare()


class ZenohSubscription:
    def __init__(self, subscriber) -> None:
        self._sub = subscriber

    def close(self) -> None:
        self._sub.undeclare()


class ZenohMailbox:
    """Newest ``capacity`` samples of a subscription in Zenoh's ring channel."""

    def __init__(self, subscriber) -> None:
        self._sub = subscriber

    def drain(self, keep: Callable[[int], int] | None = None) -> list[tuple[str, bytes]]:
        """Take every waiting sample; return the newest ``keep(n)`` of the ``n`` taken (all
        without ``keep``) as ``(key, payload)``, oldest first. Only those are copied out."""
        samples, try_recv = [], self._sub.try_recv
        while (sample := try_recv()) is not None:
            samples.append(sample)
        return [(str(s.key_expr), s.payload.to_bytes()) for s in _newest_kept(samples, keep)]

    def close(self) -> None:
        self._sub.undeclare()


class ZenohFifo:
    """Every sample of a subscription, oldest first, waiting in Zenoh's FIFO channel until
    taken: no Python runs per sample on Zenoh's threads. When ``capacity`` samples wait, Zenoh's
    network thread waits too: take them more often than that. ``zid``: the session's id when it
    stamps arrivals (``ZenohBus(stamp_arrivals=True)``), else None."""

    def __init__(self, subscriber, error, zid: str | None = None) -> None:
        self._sub, self._error, self._zid = subscriber, error, zid
        self.stamps_arrivals = zid is not None

    def take(self, limit: int, wait: bool = False) -> list[tuple[str, bytes, int | None]]:
        """Up to ``limit`` waiting samples as ``(key, payload, arrived_unix_ns)``, oldest first;
        ``wait``: block (the GIL released) until at least one came. [] when none waits, or when
        the subscription or the bus is closed and nothing waits any more. ``arrived_unix_ns``:
        when this session's Zenoh took the sample in (its timestamp, Unix time, made in Zenoh's
        network thread before any Python ran) — None unless this session stamps arrivals and
        the sample came unstamped (a publisher or router that stamps keeps its own stamp)."""
        out, channel, zid = [], self._sub.handler, self._zid  # (the handler's: close may run meanwhile)
        try:
            sample = channel.recv() if wait else channel.try_recv()
            while sample is not None:
                stamp = sample.timestamp if zid is not None else None
                arrived = stamp.get_time_as_ntp64().as_nanos() if stamp is not None and str(stamp.get_id()) == zid else None
                out.append((str(sample.key_expr), sample.payload.to_bytes(), arrived))
                sample = channel.try_recv() if len(out) < limit else None
        except self._error:  # closed: nothing more will come
            pass
        return out

    def close(self) -> None:
        self._sub.undeclare()


class ZenohBus(_BusBase):
    """A Zenoh session (real time, across processes and machines). ``stamp_arrivals``: Zenoh
    timestamps every sample this session receives unstamped as it takes it in (its network
    thread, wall clock), which ``fifo`` hands out: the recorder's receive times no longer wait
    for Python. Off by default: a stamping session also stamps what it publishes, and those
    stamps would then stand for the publish time, not the receiver's."""

    def __init__(self, config: BusConfig | None = None, *, stamp_arrivals: bool = False) -> None:
        import zenoh

        super().__init__()
        self.config = config or BusConfig()
        self.stamp_arrivals = stamp_arrivals
        self._zenoh = zenoh
        self._session = self._open(self.config)
        self._zid = str(self._session.info.zid()) if stamp_arrivals else None
        self._owned: list = []

    def _open(self, c: BusConfig):
        z, stamp = self._zenoh, self.stamp_arrivals
        try:
            if c.connect or c.listen or not c.rendezvous or c.secure:
                return z.open(c.zenoh_config(stamp_arrivals=stamp))
            try:  # rendezvous: be the first on the well-known port, or join who is
                return z.open(c.zenoh_config(listen=[c.rendezvous], stamp_arrivals=stamp))
            except z.ZError:
                host = c.rendezvous.rsplit(":", 1)[0]
                log.info("%s is taken: connecting to it", c.rendezvous)
                return z.open(c.zenoh_config(connect=[c.rendezvous], listen=[f"{host}:0"], stamp_arrivals=stamp))
        except z.ZError as exc:
            hint = (" (a secured client needs its router, the teleop node, to be running)" if c.secure else "")
            raise BusError(f"cannot open the Zenoh session with {c}: {exc}; check the endpoints "
                           f"(protocol/host:port) and that no other process listens on them{hint}") from None

    @property
    def session(self):
        """The underlying ``zenoh.Session`` (for tools that need more than put/subscribe)."""
        return self._session

    def publisher(self, key: str, *, lossless: bool = False) -> ZenohPublisher:
        """The topic's QoS (``teleop.bus.topics``); ``lossless``: reliable, congestion *block* and
        batched (not express: an express put takes a whole batch of its priority's queue, 2 deep,
        so the third put of a burst on one priority would wait for Zenoh's sending thread)."""
        self._check_open()
        lossless_qos = dict(reliable=True, congestion_block=True, express=False)
        z, q = self._zenoh, {**topics.qos(key), **(lossless_qos if lossless else {})}
        spec = topics.TOPICS.get(key)
        try:
            pub = self._session.declare_publisher(
                key,
                # "application/cdr;sensor_msgs/msg/JointState": tools can tell the type from the sample
                encoding=z.Encoding.APPLICATION_CDR.with_schema(spec.msg_type) if spec else None,
                congestion_control=z.CongestionControl.BLOCK if q["congestion_block"] else z.CongestionControl.DROP,
                priority=getattr(z.Priority, q["priority"]),
                express=q["express"],
                reliability=z.Reliability.RELIABLE if q["reliable"] else z.Reliability.BEST_EFFORT,
            )
        except z.ZError as exc:
            raise BusError(f"cannot publish on {key!r}: {exc}") from None
        wrapped = ZenohPublisher(key, pub, q)
        self._owned.append(wrapped)
        return wrapped

    def subscribe(self, key_expr: str, callback: Callback) -> ZenohSubscription:
        self._check_open()
        safe = _SafeCallback(self, key_expr, callback)

        def on_sample(sample) -> None:
            safe(str(sample.key_expr), sample.payload.to_bytes())

        try:
            sub = ZenohSubscription(self._session.declare_subscriber(key_expr, on_sample))
        except self._zenoh.ZError as exc:
            raise BusError(f"cannot subscribe to {key_expr!r}: {exc}") from None
        self._owned.append(sub)
        return sub

    def fifo(self, key_expr: str, capacity: int) -> ZenohFifo:
        """Every sample of ``key_expr``, queued in Zenoh until ``take``n (the recorder's intake)."""
        self._check_open()
        _check_capacity(capacity)
        try:
            box = ZenohFifo(self._session.declare_subscriber(key_expr, self._zenoh.handlers.FifoChannel(capacity)),
                            self._zenoh.ZError, self._zid)
        except self._zenoh.ZError as exc:
            raise BusError(f"cannot subscribe to {key_expr!r}: {exc}") from None
        self._owned.append(box)
        return box

    def mailbox(self, key_expr: str, capacity: int) -> ZenohMailbox:
        self._check_open()
        _check_capacity(capacity)
        try:
            box = ZenohMailbox(self._session.declare_subscriber(key_expr, self._zenoh.handlers.RingChannel(capacity)))
        except self._zenoh.ZError as exc:
            raise BusError(f"cannot subscribe to {key_expr!r}: {exc}") from None
        self._owned.append(box)
        return box

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for thing in reversed(self._owned):
            try:
                thing.close()
            except self._zenoh.ZError as exc:  # e.g. already undeclared
                log.debug("closing %s: %s", thing, exc)
        self._session.close()


# ---------------------------------------------------------------------------- CLI


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--connect ENDPOINT`` and ``--listen ENDPOINT`` (both repeatable)."""
    g = parser.add_argument_group("bus (Zenoh)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="connect to a peer or router, e.g. tcp/192.168.1.10:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="listen for peers, e.g. tcp/0.0.0.0:7447 (repeatable); with neither option "
                        "the node meets the others on tcp/127.0.0.1:7447")
    g.add_argument("--secure", default=None, metavar="DIR",
                   help="a secured deployment made by 'exograsp secure init DIR': use this command's "
                        "identity file in DIR (credentials and access control; see docs/deployment.md)")


def bus_config_from_args(args: argparse.Namespace, identity: str = "monitor") -> BusConfig:
    """The bus settings of a command's options; with ``--secure DIR``, ``DIR/<identity>.json5``
    (checked here, before anything starts)."""
    secure = getattr(args, "secure", None) or ""
    config = BusConfig(connect=tuple(args.connect or ()), listen=tuple(args.listen or ()), secure=secure,
                       identity=identity if secure else "")
    if config.secure:
        config.secure_file()
    return config
