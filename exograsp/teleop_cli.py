"""``exograsp node teleop`` and the passivity port of ``exograsp node exo``.

    exograsp node teleop --calibration calibration/virtual.toml --feedback-gain 0.5
    exograsp node exo --driver sim --program grasp          # passivity on at 1 kHz
    exograsp node exo --driver sim --no-passivity           # observe the port energy only

This module extends the ``node`` group of ``exograsp.node_cli`` through its public hooks
(``NodeGroup.add_node_command``, ``DeviceCommand.add_hooks``): it adds the ``teleop``
kind and gives ``node exo`` the passivity controller (``teleop.nodes.ports.PassivityPort``) as
its ``port_controller``, plus forwarding of the virtual operator's session events to
EVENTS. SIGINT/SIGTERM stop a node cleanly; it then prints its counters and loop
statistics as one JSON line.
"""

from __future__ import annotations

import logging

from exograsp import node_cli

log = logging.getLogger("exograsp.node")


def register(subparsers) -> None:
    group = node_cli.register(subparsers)
    group.add_node_command(
        "teleop", "the teleop node (mapping, force reflection, watchdogs)", _teleop_options, run_teleop_node,
        description="Run the bilateral teleop node: EXO_JOINT_STATES + HAND_CHANNEL_STATES in, "
                    "HAND_COMMANDS, EXO_MOTOR_COMMANDS, FEEDBACK, RENDERING, STATUS out (see docs/session.md).")
    exo = group.device("exo")
    g = exo.parser.add_argument_group("passivity (exograsp.teleop_cli)")
    g.add_argument("--no-passivity", action="store_true",
                   help="no damping at the actuator ports (the energy is still observed and published)")
    g.add_argument("--passivity-publish-hz", type=float, default=100.0, help="PASSIVITY rate [Hz] (100)")
    g.add_argument("--passivity-max-damping", default="", metavar="A[,A,...]",
                   help="damping cap [N m s/rad], one value or one per actuator (default: PassivityConfig's)")
    exo.add_hooks(passivity_hooks)


def _teleop_options(sp) -> None:
    sp.add_argument("--config", metavar="TOML", default=None, help="TOML file with a [teleop] table")
    sp.add_argument("--calibration", metavar="TOML", default=None,
                    help="operator calibration file (default: nominal ranges, with a warning)")
    sp.add_argument("--rate-hz", type=float, default=None, help="loop rate [Hz] (default 100, at most 1000)")
    sp.add_argument("--feedback-gain", type=float, default=None, help="scale of the force reflection gains (1.0)")
    sp.add_argument("--no-feedback", action="store_true", help="send hand commands only, zero exo torques")
    sp.add_argument("--feedback-delay-ms", type=float, default=None, help="inject a delay on the force path [ms]")


def teleop_config_from_args(args):
    from teleop.teleop_node import TeleopNodeConfig, with_overrides

    config = TeleopNodeConfig.from_toml(args.config) if args.config else TeleopNodeConfig()
    delay_s = None if args.feedback_delay_ms is None else args.feedback_delay_ms * 1e-3
    return with_overrides(config, rate_hz=args.rate_hz, feedback_gain=args.feedback_gain,
                          feedback=False if args.no_feedback else None, feedback_delay_s=delay_s)


def run_teleop_node(args) -> int:
    from hardware.uhex_kinematics import UHexKinematics

    from teleop.teleop_node import TeleopLaws, TeleopNode

    config = teleop_config_from_args(args)
    kinematics = UHexKinematics()
    laws = TeleopLaws.default(calibration_path=args.calibration, feedback_gain=config.feedback_gain,
                              actuator_limit_nm=kinematics.actuator_limit_nm)
    log.info("teleop node: %s, calibration %s", config, args.calibration or "nominal")

    def make_node(bus, clock):
        node = TeleopNode(bus, clock, config, laws=laws, kinematics=kinematics)
        node.summary = lambda: {"status": node.status}
        return node

    return node_cli.serve("teleop", make_node, args)


def passivity_hooks(args) -> node_cli.NodeHooks:
    """``node exo``: the passivity port at the motors (``--no-passivity``: observe only),
    its summary, and the virtual operator's events forwarded to EVENTS."""
    from hardware.uhex_kinematics import UHexKinematics

    from teleop.nodes.ports import OperatorEvents, PassivityPort

    caps = tuple(float(x) for x in args.passivity_max_damping.split(",") if x.strip())

    def port_controller(bus, clock, config):
        return PassivityPort.build(bus, clock, rate_hz=config.rate_hz, publish_hz=args.passivity_publish_hz,
                                   enabled=not args.no_passivity, max_damping_nm_s_rad=caps,
                                   actuator_limit_nm=UHexKinematics().actuator_limit_nm)

    def on_cycle(node, bus, clock):
        events = OperatorEvents.for_driver(node.driver, bus, clock)
        return (lambda k: events.poll()) if events is not None else None

    return node_cli.NodeHooks(port_controller=port_controller, on_cycle=on_cycle,
                              summary=lambda node: {"passivity": node.port_controller.summary()})
