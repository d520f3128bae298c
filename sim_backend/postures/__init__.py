"""Operator posture data (Feix taxonomy grasps, open configurations) and posture programs.

``feix.toml`` and ``open.toml`` hold operator joint angles per ``hardware.uhex.JOINT_NAMES``;
``programs/*.toml`` hold scripted sessions. Loaded and validated by
``sim_backend.postures.loader``."""

from pathlib import Path

POSTURES_DIR = Path(__file__).parent
PROGRAMS_DIR = POSTURES_DIR / "programs"
#: The object of each taxonomy grasp (``exograsp demos taxonomy``).
TAXONOMY_OBJECTS = POSTURES_DIR / "taxonomy_objects.toml"
