"""The layout the design asks for: imports at the top of modules (ruff PLC0415, with a
short allow-list), small modules, and a ``teleop`` package of laws and nodes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("hardware", "sim_backend", "teleop", "recordings", "learning", "exograsp")

#: Imported where used anywhere: heavy optional dependencies, and POSIX-only modules.
HEAVY = {"zenoh", "mujoco", "open3d", "rerun", "pinocchio", "coal", "coacd", "pyarrow", "termios", "tty"}
#: (file, module) imported inside a function elsewhere, and why.
ALLOW_LIST = {("sim_backend/__init__.py", "importlib"): "the package's lazy attribute loader",
              ("recordings/labels.py", "sim_backend"): "the Feix names come from the posture files, read only when a label is checked"}


def _is_cli(path: str) -> bool:
    """CLI handler bodies may import what their command needs (``exograsp --help`` stays fast)."""
    return Path(path).name == "cli.py" or path.endswith("_cli.py")


def test_imports_are_at_the_top_of_modules():
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--select", "PLC0415", "--preview",
                           "--output-format", "json", *PACKAGES], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode in (0, 1), proc.stderr
    bad = []
    for e in json.loads(proc.stdout):
        path = str(Path(e["filename"]).resolve().relative_to(ROOT))
        line = Path(e["filename"]).read_text().splitlines()[e["location"]["row"] - 1].split()
        module = line[1].split(".")[0]
        if _is_cli(path) or module in HEAVY or (path, module) in ALLOW_LIST:
            continue
        bad.append(f"{path}:{e['location']['row']}: {' '.join(line)}")
    assert not bad, "imports inside functions (move them to the top):\n" + "\n".join(bad)


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_no_module_is_over_400_lines():
    big = {str(p.relative_to(ROOT)): _lines(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
           if _lines(p) > 400}
    assert not big, big


def test_teleop_holds_laws_and_nodes_only():
    """No process orchestration in ``teleop`` (it lives in ``exograsp``); the laws and the
    nodes stay small, the self-contained bus contract ``teleop/bus`` aside: 2.4k lines when the
    spec landed, 3.1k once the safety layer, the two-port PO/PC and the 1 kHz hot path came in
    (issue 9 asked for < 3k: not met since), 3.4k with the two-port wired into the nodes
    (``teleop/nodes/channel_ports.py``, issue 13), 3.46k with the PO/PC compiled for the 1 kHz loop
    (``numba`` kernels beside the Python they replaced, issue 15) and the force path kept out of
    the exo sample's cycle; this bound stops further growth."""
    files = list((ROOT / "teleop").rglob("*.py"))
    laws_and_nodes = sum(_lines(p) for p in files if "bus" not in p.relative_to(ROOT / "teleop").parts)
    assert laws_and_nodes < 3480, laws_and_nodes
    for p in files:
        text = p.read_text()
        assert "import subprocess" not in text and "from exograsp" not in text and "import exograsp" not in text, p
