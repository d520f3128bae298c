"""The bus contract, self-contained (it imports only ``hardware`` helpers and
``teleop.errors``): topic keys with their types, rates and QoS (``teleop.bus.topics``), the
CDR codec of their payloads (``teleop.bus.codec``), and the two buses with one interface
(``teleop.bus.transport``: ``ZenohBus`` across processes; ``teleop.bus.local``: ``LocalBus`` in
one process).
``teleop`` (nodes), ``recordings`` and users' own tools import it; see docs/bus.md."""

from teleop.bus import codec, topics
from teleop.bus.local import LocalBus
from teleop.bus.transport import BusConfig, ZenohBus, add_bus_arguments, bus_config_from_args

__all__ = ["BusConfig", "LocalBus", "ZenohBus", "add_bus_arguments", "bus_config_from_args", "codec", "topics"]
