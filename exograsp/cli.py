"""The ``exograsp`` command: one subcommand per user task, each defined by its own package.

Every module in ``COMMAND_MODULES`` has ``register(subparsers)``, which adds its
subcommands and sets ``func`` on each parser; heavy imports happen inside ``func`` so that
``exograsp --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from exograsp import __version__

COMMAND_MODULES: tuple[str, ...] = (
    "exograsp.node_cli",
    "exograsp.spec_cli",
    "exograsp.session_cli",
    "exograsp.emulate_cli",
    "recordings.cli",
    "recordings.view_cli",
    "exograsp.topic_cli",
    "sim_backend.cli",
    "learning.cli",
    "exograsp.secure",
    "learning.synergy_cli",
    "exograsp.demos_cli",
    "exograsp.bench",
    "exograsp.experiment.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="exograsp",
        description=(
            "Bilateral teleoperation of a Schunk SVH hand from a U-HEx exoskeleton, "
            "recording of grasp demonstrations, and learning of categorical grasps."
        ),
        epilog="Run 'exograsp COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"exograsp {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
