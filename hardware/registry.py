"""Drivers by name: ``open_hand_driver('sim')``, ``open_exo_driver('uhex-can', ...)``.

A driver is registered as an import path (``'module:Class'``), so this package never
imports the packages that implement drivers (``sim_backend`` imports ``hardware``, not the
other way round). Third-party drivers register through the entry-point groups
``exograsp.hand_drivers`` and ``exograsp.exo_drivers``.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from hardware.driver import Driver, ExoDriver, HandDriver
from hardware.errors import DriverNotFoundError

HAND_DRIVERS: dict[str, str] = {
    "sim": "sim_backend.sim_hand:SimHand",
    "svh-serial": "hardware.svh_serial.driver:SvhSerialHand",
}
EXO_DRIVERS: dict[str, str] = {
    "sim": "sim_backend.sim_exo:SimExo",
    "uhex-can": "hardware.uhex_can.driver:UHexCanExo",
}


def _with_plugins(builtin: dict[str, str], group: str) -> dict[str, str]:
    found = dict(builtin)
    for ep in entry_points(group=group):
        found.setdefault(ep.name, ep.value)
    return found


def hand_driver_names() -> list[str]:
    return sorted(_with_plugins(HAND_DRIVERS, "exograsp.hand_drivers"))


def exo_driver_names() -> list[str]:
    return sorted(_with_plugins(EXO_DRIVERS, "exograsp.exo_drivers"))


def _load(kind: str, name: str, table: dict[str, str], base: type[Driver]) -> type[Driver]:
    if name not in table:
        raise DriverNotFoundError(
            f"no {kind} driver named {name!r}; valid names: {', '.join(sorted(table))}"
        )
    module_name, _, attr = table[name].partition(":")
    cls = getattr(importlib.import_module(module_name), attr)
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise DriverNotFoundError(f"{table[name]} (driver {name!r}) is not a {base.__name__}")
    return cls


def hand_driver_class(name: str) -> type[HandDriver]:
    return _load("hand", name, _with_plugins(HAND_DRIVERS, "exograsp.hand_drivers"), HandDriver)


def exo_driver_class(name: str) -> type[ExoDriver]:
    return _load("exo", name, _with_plugins(EXO_DRIVERS, "exograsp.exo_drivers"), ExoDriver)


def open_hand_driver(name: str, **kwargs) -> HandDriver:
    """A new, disconnected hand driver of the named kind (``kwargs`` go to its constructor)."""
    return hand_driver_class(name)(**kwargs)


def open_exo_driver(name: str, **kwargs) -> ExoDriver:
    """A new, disconnected exoskeleton driver of the named kind."""
    return exo_driver_class(name)(**kwargs)
