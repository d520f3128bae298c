"""The real devices' options on ``exograsp node``: ``node hand --port DEV`` (``svh-serial``)
and ``node exo --can-interface IF --can-channel CH [--can-bitrate B] [--can-udp-port P]``
(``uhex-can``), through the node command's hooks; ``add_can_arguments`` is shared with
``exograsp emulate uhex``."""

from __future__ import annotations

from dataclasses import replace

from exograsp import node_cli
from teleop.errors import TeleopError

CAN_FIELDS = {"can_interface": "interface", "can_channel": "channel", "can_bitrate": "bitrate",
              "can_udp_port": "udp_port"}


def add_can_arguments(parser, required: bool = False) -> None:
    """``--can-interface``, ``--can-channel``, ``--can-bitrate``, ``--can-udp-port`` (defaults:
    None, i.e. the driver config's: socketcan, can0, 1000000, python-can's port)."""
    parser.add_argument("--can-interface", required=required, default=None, metavar="IF",
                        help="python-can interface: socketcan, udp_multicast, pcan, ... (default socketcan)")
    parser.add_argument("--can-channel", required=required, default=None, metavar="CH",
                        help="channel: can0, or a multicast group such as 239.74.163.2 for udp_multicast")
    parser.add_argument("--can-bitrate", type=int, default=None, metavar="B", help="bit/s (default 1000000)")
    parser.add_argument("--can-udp-port", type=int, default=None, metavar="PORT",
                        help="udp_multicast only: its UDP port (default python-can's, 43113)")


def register(subparsers) -> None:
    group = node_cli.register(subparsers)
    hand = group.device("hand")
    hand.parser.add_argument("--port", default=None, metavar="DEV",
                             help="svh-serial: the hand's serial port (/dev/ttyUSB0, /dev/svh, a pty)")
    hand.add_hooks(_port_hooks)
    exo = group.device("exo")
    add_can_arguments(exo.parser.add_argument_group("uhex-can bus"))
    exo.add_hooks(_can_hooks)


def _port_hooks(args):
    if args.port is None:
        return None
    if args.driver != "svh-serial":
        raise TeleopError(f"--port needs --driver svh-serial, got --driver {args.driver}")
    from hardware.svh_serial import SvhSerialConfig

    def driver_kwargs(kwargs, clock):
        return {**kwargs, "config": replace(kwargs.get("config") or SvhSerialConfig(), port=args.port)}

    return node_cli.NodeHooks(driver_kwargs=driver_kwargs)


def _can_hooks(args):
    given = {field: getattr(args, flag) for flag, field in CAN_FIELDS.items() if getattr(args, flag) is not None}
    if not given:
        return None
    if args.driver != "uhex-can":
        flags = ", ".join("--" + f.replace("_", "-") for f in CAN_FIELDS if getattr(args, f) is not None)
        raise TeleopError(f"{flags} need --driver uhex-can, got --driver {args.driver}")
    from hardware.uhex_can import UHexCanConfig

    def driver_kwargs(kwargs, clock):
        return {**kwargs, "config": replace(kwargs.get("config") or UHexCanConfig(), **given)}

    return node_cli.NodeHooks(driver_kwargs=driver_kwargs)
