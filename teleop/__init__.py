"""The bilateral controller as pure laws (calibration, mapping, filter, force reflection,
passivity, null-space), the nodes that wire them to the bus, and the bus contract
(``teleop.bus``: topics, codec, Zenoh and local buses). Sessions (orchestration of the
nodes, real time and lockstep) live in the app layer ``exograsp``."""

import importlib as _importlib

#: Public names, imported on first use so that ``import teleop.passivity`` (a pure law)
#: does not pull in Zenoh or rosbags: name -> module.
_LAZY: dict[str, str] = {
    # bus, codec, timing, nodes
    "BusConfig": "teleop.bus.transport",
    "LocalBus": "teleop.bus.transport",
    "ZenohBus": "teleop.bus.transport",
    "add_bus_arguments": "teleop.bus.transport",
    "bus_config_from_args": "teleop.bus.transport",
    "TOPICS": "teleop.bus.topics",
    "TopicSpec": "teleop.bus.topics",
    "RateLimiter": "teleop.rate",
    "Watchdog": "teleop.watchdog",
    "HandNode": "teleop.nodes",
    "HandNodeConfig": "teleop.nodes",
    "ExoNode": "teleop.nodes",
    "ExoNodeConfig": "teleop.nodes",
    "run_lockstep": "teleop.runner",
    "run_realtime": "teleop.runner",
    # teleop node and sessions
    "TeleopNode": "teleop.teleop_node",
    "TeleopNodeConfig": "teleop.teleop_node",
    "TeleopLaws": "teleop.teleop_node",
    "PassivityPort": "teleop.nodes.ports",
    "OperatorEvents": "teleop.nodes.ports",
    "CalibrationCollector": "teleop.operator_calibration",
    # control laws (pure numpy)
    "Calibration": "teleop.calibration",
    "CalibrationRecorder": "teleop.calibration",
    "GuidedCalibration": "teleop.calibration",
    "JointMapping": "teleop.mapping",
    "MappingConfig": "teleop.mapping",
    "fit_thumb_coefficients": "teleop.mapping",
    "FilterConfig": "teleop.filters",
    "TargetFilter": "teleop.filters",
    "ForceReflection": "teleop.force_reflection",
    "ForceReflectionConfig": "teleop.force_reflection",
    "NullSpaceSolver": "teleop.nullspace",
    "NullSpaceConfig": "teleop.nullspace",
    "PassivityController": "teleop.passivity",
    "PassivityConfig": "teleop.passivity",
    "damping_cap_nm_s_rad": "teleop.passivity",
    "CalibrationError": "teleop.errors",
    "TeleopConfigError": "teleop.errors",
    "TeleopError": "teleop.errors",
    "CodecError": "teleop.errors",
    "BusError": "teleop.errors",
}


#: Modules that moved into ``teleop.bus`` (``from teleop import codec`` keeps working).
_MOVED = {"codec": "teleop.bus.codec", "topics": "teleop.bus.topics"}


def __getattr__(name: str):
    if name in _MOVED:
        return _importlib.import_module(_MOVED[name])
    if name in _LAZY:
        return getattr(_importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'teleop' has no attribute {name!r}")
