"""The bilateral controller as pure laws (calibration, mapping, filter, force reflection,
passivity, null-space, safety limits), the nodes that wire them to the bus, and the bus contract
(``teleop.bus``: topics, codec, Zenoh and local buses). Sessions (orchestration of the
nodes, real time and lockstep) live in the app layer ``exograsp``."""

import importlib as _importlib

#: Public names by module, imported on first use so that ``import teleop.passivity`` (a
#: pure law) does not pull in Zenoh or rosbags.
_PUBLIC: dict[str, str] = {
    "teleop.bus.transport": "BusConfig ZenohBus add_bus_arguments bus_config_from_args",
    "teleop.bus.local": "LocalBus",
    "teleop.bus.topics": "TOPICS TopicSpec",
    "teleop.rate": "RateLimiter", "teleop.watchdog": "Watchdog", "teleop.runner": "run_lockstep run_realtime",
    "teleop.nodes": "HandNode HandNodeConfig ExoNode ExoNodeConfig",
    "teleop.nodes.ports": "PassivityPort",
    "teleop.teleop_node": "TeleopNode TeleopNodeConfig", "teleop.laws": "TeleopLaws",
    "teleop.calibration": "Calibration CalibrationRecorder GuidedCalibration",
    "teleop.mapping": "JointMapping MappingConfig fit_thumb_coefficients",
    "teleop.filters": "FilterConfig TargetFilter",
    "teleop.force_reflection": "ForceReflection ForceReflectionConfig",
    "teleop.nullspace": "NullSpaceSolver NullSpaceConfig",
    "teleop.passivity": "PassivityController PassivityConfig PortObserver damping_cap_nm_s_rad",
    "teleop.passivity_twoport": "TwoPortChannel MasterPort SlavePort",
    "teleop.safety": "HandLimits ExoLimits HandGuard ExoGuard EStop",
    "teleop.errors": "CalibrationError TeleopConfigError TeleopError CodecError BusError",
    # modules that moved into ``teleop.bus`` (``from teleop import codec`` keeps working)
    "teleop.bus": "codec topics",
}
_LAZY = {name: module for module, names in _PUBLIC.items() for name in names.split()}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(_importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'teleop' has no attribute {name!r}")
