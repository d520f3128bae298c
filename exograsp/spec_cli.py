"""``exograsp spec show|check``: the effective session spec, and checking a spec file.

    exograsp spec show                                   # every setting with its default
    exograsp spec show --config my.toml --set teleop.rate_hz=200
    exograsp spec check sessions/<id>.spec.toml          # "ok: ..." or one error naming the key
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from exograsp.node_cli import add_spec_arguments


def register(subparsers) -> None:
    p = subparsers.add_parser("spec", help="show the effective session spec or check a spec file",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="spec_command", metavar="COMMAND", required=True)
    show = sub.add_parser("show", help="print the effective spec as TOML (file, then --set)",
                          description="Print the session spec that a session with these options would run, "
                                      "as a TOML file that 'exograsp session --config' accepts.")
    add_spec_arguments(show)
    show.set_defaults(func=run_show)
    check = sub.add_parser("check", help="validate a spec file (unknown keys, types, ranges)",
                           description="Load FILE as a session spec: print 'ok: FILE' and exit 0, or one line "
                                       "naming the bad key and exit 1.")
    check.add_argument("file", type=Path, metavar="FILE.toml")
    check.set_defaults(func=run_check)


def run_show(args) -> int:
    from exograsp.spec_io import load_spec, spec_to_toml
    from teleop.errors import TeleopError

    try:
        print(spec_to_toml(load_spec(args.spec, args.sets)), end="")
    except TeleopError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


def run_check(args) -> int:
    from exograsp.spec_io import load_spec
    from teleop.errors import TeleopError

    try:
        load_spec(args.file)
    except TeleopError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"ok: {args.file}")
    return 0
