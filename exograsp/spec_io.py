"""Reading, changing and writing a ``SessionSpec``: one loader for nested TOML, one
override syntax, one TOML writer.

    spec = load_spec("session.toml", sets=["teleop.rate_hz=200", "scenario.object.name=sphere"])
    print(spec_to_toml(spec))                 # the effective spec, loadable again

``--set KEY=VALUE``: ``KEY`` a dotted path (``teleop.force_reflection.gain``), ``VALUE`` a
TOML value (``[0.0, 0.3, 0.3, 0.3, 0.3]``, ``true``, ``'"text"'``; a bare word is taken
as text). Sets apply after the file, in order. The loader then fills the simulation's
choices the file left open (``scenario.program`` from the object, the passivity damping
caps of a sim exo) and checks every key and value; an error names the key and, for an
unknown one, the valid keys of its table.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path

from exograsp import sim_scenario
from exograsp.spec import SessionSpec, SpecError, driver_class
from hardware.errors import HardwareError
from teleop.calibration import toml_value
from teleop.errors import TeleopError

#: Errors a component's own ``__post_init__`` may raise; reworded as ``SpecError``.
_COMPONENT_ERRORS = (TeleopError, HardwareError, ValueError, TypeError)


def load_spec(path: str | Path | None = None, sets=(), data: dict | None = None,
              values: dict | None = None) -> SessionSpec:
    """The ``SessionSpec`` of a TOML file (defaults without one, or the tables ``data``
    instead), with the ``--set`` items ``sets`` applied, then ``values`` (dotted key →
    value, as ``--set`` from Python), the simulation's defaults filled, all checked."""
    data = _copy(read_spec_data(path) if path is not None else data or {})
    for key, value in [parse_set(item) for item in sets] + list((values or {}).items()):
        set_key(data, key, list(value) if isinstance(value, tuple) else value)
    return build(SessionSpec, resolve_defaults(data), "")


def parse_set(item: str) -> tuple[str, object]:
    """``"a.b=VALUE"`` → ``("a.b", value)`` with VALUE read as TOML (a bare word as text)."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise SpecError(f"--set expects KEY=VALUE with a dotted KEY (teleop.rate_hz=200), got {item!r}")
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if raw.strip() and all(c.isalnum() or c in "_-./" for c in raw.strip()):
            return key, raw.strip()
        raise SpecError(f"--set {key}: {raw!r} is not a TOML value; quote text as '\"...\"'") from None


def set_key(data: dict, key: str, value) -> None:
    """Put ``value`` at the dotted ``key`` of the nested dict ``data`` (tables are created)."""
    *tables, last = key.split(".")
    node = data
    for i, name in enumerate(tables):
        node = node.setdefault(name, {})
        if not isinstance(node, dict):
            raise SpecError(f"--set {key}: {'.'.join(tables[:i + 1])} is a value, not a table")
    node[last] = value


def resolve_defaults(data: dict) -> dict:
    """The simulation's choices a spec left open, written into it (so that the effective
    spec says them): a sim exo's program for the object and its port masses (passivity)."""
    table = lambda d, key: d.get(key, {}) if isinstance(d.get(key, {}), dict) else None  # noqa: E731
    exo = table(data, "exo")
    if exo is None or exo.get("driver", "sim") != "sim":
        return data  # (a value where a table belongs is reported by ``build``)
    scenario = table(data, "scenario")
    if scenario is not None and not scenario.get("program"):
        obj = table(scenario, "object")
        name = obj.get("name", "glass") if obj is not None else None
        program = sim_scenario.PROGRAM_FOR_OBJECT.get(name) if isinstance(name, str) else None
        data["scenario"] = {**scenario, "program": program or "power_sphere"}
    teleop = table(data, "teleop")
    passivity = table(teleop, "passivity") if teleop is not None else None
    if passivity is None:
        return data
    data["teleop"] = {**teleop, "passivity": passivity}
    if "port_mass_nm_s_rad" not in passivity:
        rate_hz = exo.get("rate_hz", 1000.0)
        if isinstance(rate_hz, (int, float)) and not isinstance(rate_hz, bool) and rate_hz > 0:
            passivity["port_mass_nm_s_rad"] = list(sim_scenario.sim_damping_caps(float(rate_hz)))
    return data


def build(cls, data, path: str):
    """An instance of the dataclass ``cls`` from the table ``data`` at dotted ``path``."""
    if not isinstance(data, dict):
        raise SpecError(f"{path or 'spec'}: expected a table, got {_shown(data)}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise SpecError(f"{_join(path, unknown[0])}: unknown key; valid keys of "
                        f"[{path or 'top level'}]: {', '.join(names)}")
    kwargs = {}
    for name in names:  # tables left out are built too: their drivers' options get resolved
        if name in data and name != "options":
            kwargs[name] = coerce(data[name], hints[name], _join(path, name))
        elif dataclasses.is_dataclass(hints[name]):
            kwargs[name] = build(hints[name], {}, _join(path, name))
    if "options" in names:
        kwargs["options"] = _options(path, data.get("driver", "sim"), data.get("options", {}))
    try:
        return cls(**kwargs)
    except SpecError:
        raise
    except _COMPONENT_ERRORS as exc:
        raise SpecError(f"{path or 'spec'}: {exc}") from None


def _options(path: str, driver, values):
    """``[hand.options]`` / ``[exo.options]``: the driver's config dataclass."""
    try:
        cls = driver_options_class(driver_class(path, str(driver)))
    except HardwareError as exc:
        raise SpecError(f"{path}.driver: {exc}") from None
    if cls is None:
        if values:
            raise SpecError(f"{path}.options: driver {driver!r} takes no options, got {sorted(values)}")
        return None
    return build(cls, values, f"{path}.options")


def driver_options_class(cls):
    """The dataclass type of a driver constructor's ``config`` parameter, or None."""
    try:
        hint = typing.get_type_hints(cls.__init__).get("config")
    except (NameError, TypeError, AttributeError):  # unresolvable annotations: no config class
        return None
    for candidate in (hint, *typing.get_args(hint)):
        if isinstance(candidate, type) and dataclasses.is_dataclass(candidate):
            return candidate
    return None


def coerce(value, hint, key: str):
    """``value`` (from TOML) as the type ``hint``, or ``SpecError`` naming ``key``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return build(hint, value, key)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and value == "none":
            return None
        errors = []
        for alternative in (a for a in args if a is not type(None)):
            try:
                return coerce(value, alternative, key)
            except SpecError as exc:
                errors.append(str(exc).split(": ", 1)[1])
        raise SpecError(f"{key}: {' or '.join(errors)}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise SpecError(f"{key}: expected an array, got {_shown(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise SpecError(f"{key}: expected an array of {len(args)} values, got {len(value)}")
        return tuple(coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(f"{key}: expected a number, got {_shown(value)}")
        return _checked_number(float(value), key)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SpecError(f"{key}: expected an integer, got {_shown(value)}")
        return value
    if hint in (bool, str):
        if not isinstance(value, hint):
            raise SpecError(f"{key}: expected {'true or false' if hint is bool else 'a string'}, got {_shown(value)}")
        return value
    return value  # ``object``: checked by the owner


def _checked_number(x: float, key: str) -> float:
    name = key.rsplit(".", 1)[-1].split("[")[0]
    if not math.isfinite(x):
        raise SpecError(f"{key}: expected a finite number, got {x!r}")
    if (name.endswith("_hz") or name.endswith("timeout_s")) and not x > 0:
        raise SpecError(f"{key}: expected a value > 0, got {x!r}")
    if name.endswith("_s") and x < 0:
        raise SpecError(f"{key}: expected a time >= 0 s, got {x!r}")
    return x


def spec_to_dict(obj):
    """A dataclass tree as nested dicts of TOML values (tuples → lists, None → "none")."""
    if dataclasses.is_dataclass(obj):
        return {f.name: spec_to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.init and not (f.name == "options" and getattr(obj, f.name) is None)}
    if isinstance(obj, dict):
        return {k: spec_to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [spec_to_dict(v) for v in obj]
    return "none" if obj is None else obj


def spec_to_toml(spec: SessionSpec) -> str:
    """The spec as a nested TOML document (``load_spec`` reads it back equal)."""
    lines: list[str] = []

    def table(d: dict, path: str) -> None:
        values = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if path:
            lines.append(f"\n[{path}]")
        lines.extend(f"{k} = {toml_value(v)}" for k, v in values.items())
        for k, v in d.items():
            if isinstance(v, dict):
                table(v, _join(path, k))

    table(spec_to_dict(spec), "")
    return "\n".join(lines).lstrip("\n") + "\n"


def write_spec(spec: SessionSpec, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(spec_to_toml(spec))
    return path


def _copy(d):
    return {k: _copy(v) for k, v in d.items()} if isinstance(d, dict) else d


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _shown(value) -> str:
    return f"{value!r} ({type(value).__name__})"


def read_spec_data(path: str | Path | None) -> dict:
    """The nested tables of a spec file as dicts, unchecked (``{}`` for None)."""
    if path is None:
        return {}
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"session spec {path}: cannot read it as TOML: {exc}") from None
