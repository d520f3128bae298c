"""The real devices' command-line options, as shorthands of spec keys (each is one ``--set``).

``node hand --port DEV`` and ``session --hand-port DEV``: ``hand.options.port`` of the
``svh-serial`` driver. ``--can-interface IF --can-channel CH [--can-bitrate B]
[--can-udp-port P]`` (``node exo``, ``session``, ``emulate uhex``): ``exo.options.*`` of
the ``uhex-can`` driver (``hardware.uhex_can.UHexCanConfig``).
"""

from __future__ import annotations

#: CAN flag (argparse dest) → the key of ``UHexCanConfig`` under ``exo.options``.
CAN_SHORTHANDS = {"can_interface": "exo.options.interface", "can_channel": "exo.options.channel",
                  "can_bitrate": "exo.options.bitrate", "can_udp_port": "exo.options.udp_port"}


def add_can_arguments(parser, required: bool = False) -> None:
    """``--can-interface``, ``--can-channel``, ``--can-bitrate``, ``--can-udp-port`` (defaults:
    None, i.e. the driver config's: socketcan, can0, 1000000, python-can's port)."""
    parser.add_argument("--can-interface", required=required, default=None, metavar="IF",
                        help="exo.options.interface (uhex-can): python-can interface, socketcan (default), "
                             "udp_multicast, pcan, ...")
    parser.add_argument("--can-channel", required=required, default=None, metavar="CH",
                        help="exo.options.channel: can0 (default), or a multicast group such as 239.74.163.2 "
                             "for udp_multicast")
    parser.add_argument("--can-bitrate", type=int, default=None, metavar="B",
                        help="exo.options.bitrate [bit/s] (1000000)")
    parser.add_argument("--can-udp-port", type=int, default=None, metavar="PORT",
                        help="exo.options.udp_port: udp_multicast's UDP port (0: python-can's, 43113)")
