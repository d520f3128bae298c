"""LeRobot's own loader (``LeRobotDataset``) opens our v3 export: episodes, frames, features and
values as exported. Runs where lerobot imports: in this interpreter, or in the one named by
``EXOGRASP_LEROBOT_PYTHON`` (lerobot imports torch, kept out of the project's install; see
docs/recordings.md for a separate venv); skipped otherwise."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from recordings.lerobot_export import export_lerobot
from tests.test_recorder import record_lockstep

PROBE = """
import json, sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("local/exograsp", root=sys.argv[1])
rows = [ds[i] for i in (0, len(ds) // 2, len(ds) - 1)]
print(json.dumps({
    "num_episodes": ds.num_episodes, "num_frames": ds.num_frames, "len": len(ds), "fps": ds.fps,
    "features": sorted(ds.features),
    "rows": [{k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in r.items()} for r in rows],
    "picked": [0, len(ds) // 2, len(ds) - 1],
}))
"""


def lerobot_python() -> str | None:
    if importlib.util.find_spec("lerobot") is not None:
        return sys.executable
    return os.environ.get("EXOGRASP_LEROBOT_PYTHON") or None


@pytest.mark.slow
@pytest.mark.skipif(lerobot_python() is None, reason="lerobot is not importable (set EXOGRASP_LEROBOT_PYTHON)")
def test_lerobot_dataset_opens_the_export(tmp_path):
    rec = tmp_path / "s.mcap"
    record_lockstep(rec, 2.0, {20: "s", 100: "m", 200: "e", 220: "s", 260: "d", 300: "s", 380: "e"})
    out = tmp_path / "ds"
    export_lerobot([rec], out, fps=30.0)
    proc = subprocess.run([lerobot_python(), "-c", PROBE, str(out)], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    info = json.loads((out / "meta/info.json").read_text())
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    assert got["num_episodes"] == info["total_episodes"] == 2  # the discarded episode left out
    assert got["num_frames"] == got["len"] == info["total_frames"] == len(data["index"]) > 30
    assert got["fps"] == 30
    assert {"observation.state", "action", "observation.effort", "observation.feedback_torque",
            "timestamp", "episode_index"} <= set(got["features"])
    for i, row in zip(got["picked"], got["rows"]):
        np.testing.assert_allclose(row["observation.state"], data["observation.state"][i], rtol=1e-6)
        np.testing.assert_allclose(row["action"], data["action"][i], rtol=1e-6)
        assert int(row["episode_index"]) == data["episode_index"][i]
        assert abs(float(row["timestamp"]) - data["timestamp"][i]) < 1e-6
