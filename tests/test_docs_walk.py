"""docs/spec.md shows the walk of one parameter from the TOML to its law, in at most 4
hops, through names that exist; and the docs show what the commands really print."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import numpy as np

from exograsp.build import build_nodes
from exograsp.spec_io import load_spec
from hardware.clock import SimClock
from teleop.bus import LocalBus
from teleop.calibration import Calibration

DOCS = Path(__file__).resolve().parent.parent / "docs"


def _walk() -> list[str]:
    text = (DOCS / "spec.md").read_text()
    block = text.split("<!-- walk:")[1].split("<!-- /walk -->")[0]
    return [line for line in block.splitlines() if re.match(r"^\d+\. ", line)]


def test_the_walk_of_a_parameter_has_at_most_4_hops_through_real_names():
    hops = _walk()
    assert 2 <= len(hops) <= 4, hops
    names = {"exograsp.spec_io.load_spec", "exograsp.build.build_nodes"}
    for name in names:
        module, attr = name.rsplit(".", 1)
        assert hasattr(importlib.import_module(module), attr), name
        assert any(name in hop for hop in hops), name
    assert hops[0].startswith("1. `teleop.force_reflection.gain`") and "ForceReflection.operator_torques" in hops[-1]


def test_the_walk_is_what_the_code_does():
    """The gain of the TOML is the law's gain times feedback_gain (hop 3), in the law that
    computes the torques (hop 4)."""
    spec = load_spec(values={"teleop.force_reflection.gain": [0.0, 0.2, 0.3, 0.3, 0.3], "teleop.feedback_gain": 0.5})
    built = build_nodes(spec, LocalBus(), SimClock(), only=("teleop",), calibration=Calibration.nominal())
    reflection = built.nodes["teleop"].laws.reflection
    assert reflection.config.gain == (0.0, 0.1, 0.15, 0.15, 0.15)
    assert np.all(reflection.operator_torques(np.full(9, 0.5))[:5] == 0.0)


def test_the_session_docs_show_what_the_command_prints():
    """The readable summary by default (its first line as ``summary.print_summary`` writes
    it), one JSON line only with ``--json``."""
    text = (DOCS / "session.md").read_text()
    assert "session (realtime) finished" in text and "effective spec: " in text
    assert "With `--json` it\nprints one JSON line" in text
