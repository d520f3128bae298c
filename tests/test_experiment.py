"""``exograsp experiment``: options and test meshes; ``--quick`` end to end (slow); ``exograsp infer``."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from exograsp.experiment.errors import ExperimentError
from exograsp.experiment.run import ExperimentConfig, load_test_meshes, run_experiment
from learning.categories import generate_instances

ROOT = Path(__file__).resolve().parents[1]


def _write_obj(path: Path, verts, faces) -> None:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def test_test_meshes_are_loaded_and_bad_ones_named(tmp_path):
    from sim_backend.objects import make_sphere

    s = make_sphere(0.035)
    _write_obj(tmp_path / "ball.obj", s.vertices_m, s.faces)
    objs = load_test_meshes(tmp_path, "sphere")
    assert len(objs) == 1 and objs[0].name == "ball"
    assert np.ptp(objs[0].vertices_m[:, 2]) == pytest.approx(0.07, abs=1e-3)
    (tmp_path / "empty.stl").write_bytes(b"")
    with pytest.raises(ExperimentError, match="empty.stl"):
        load_test_meshes(tmp_path, "sphere")
    with pytest.raises(ExperimentError, match="no .obj/.stl/.ply"):
        load_test_meshes(_empty_dir(tmp_path), "sphere")


def _empty_dir(tmp_path: Path) -> Path:
    d = tmp_path / "none"
    d.mkdir()
    return d


def test_bad_options_are_clear_errors(tmp_path):
    with pytest.raises(ExperimentError, match="unknown category 'cup'"):
        run_experiment(ExperimentConfig(categories=("cup",), out=str(tmp_path)))
    with pytest.raises(ExperimentError, match="exactly one --category"):
        run_experiment(ExperimentConfig(categories=("sphere", "glass"), test_meshes=str(tmp_path), out=str(tmp_path)))
    with pytest.raises(ExperimentError, match="--jobs"):
        run_experiment(ExperimentConfig(categories=("sphere",), jobs=0, out=str(tmp_path)))
    with pytest.raises(ExperimentError, match="--validation"):
        run_experiment(ExperimentConfig(categories=("sphere",), validation=True, test_meshes=str(tmp_path),
                                        out=str(tmp_path)))


def test_mugs_have_two_parts_within_their_constraints():
    objs, clouds = generate_instances("mug", 6, 3, 1)
    for o, c in zip(objs, clouds):
        assert set(o.params["activations"]) == {"body", "handle"}
        width, height = np.ptp(o.vertices_m[:, 0]), np.ptp(o.vertices_m[:, 2])
        assert 0.08 <= width <= 0.15 and 0.07 <= height <= 0.13
        assert width > o.params["diameter_m"] + 0.015  # the handle sticks out of the body
        assert len(c) > 200
    reach = [o.params["handle_reach_m"] for o in objs]
    assert np.ptp(reach) > 1e-3  # the handle part varies on its own


@pytest.mark.slow
@pytest.mark.timeout(2400)  # about a minute on a quiet 2-core machine; far longer when it is shared (3 demos,
# 2 test objects, the ablations on the first only)
def test_quick_experiment_end_to_end_then_infer(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = tmp_path / "exp"
    run = subprocess.run([sys.executable, "-m", "exograsp", "experiment", "--category", "sphere", "--quick",
                          "--n-test", "2", "--jobs", "2", "--out", str(out), "--json"], capture_output=True, text=True,
                         env=env, timeout=2000)
    assert run.returncode == 0, run.stderr[-2000:]
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    sphere = summary["categories"]["sphere"]
    assert sphere["n"] == 2 and 0 <= sphere["success"] <= 2
    assert sphere["success"] >= 1  # the learned grasp lifts novel spheres
    assert set(summary["inference_s"]) == {"registration", "gp", "ik", "total"}
    assert 0 < summary["inference_s"]["total"]["median"] < 10
    results = json.loads((out / "results.json").read_text())
    trials = results["categories"]["sphere"]["trials"]
    assert all(t["outcomes"]["learned"]["failure"] in ("", "collided", "missed", "slipped", "perception", "ik_failed")
               for t in trials)
    assert results["ik"].startswith("learning.synergy_ik") and all(t["ik"].get("ik") == "synergy_ik" for t in trials)
    assert len(list((out / "recordings" / "sphere").glob("*.mcap"))) == 3  # one recorded session per object
    assert set(trials[0]["outcomes"]) == {"learned", "learned_no_ik", "mean", "nearest"}  # quick: ablations once
    assert set(trials[1]["outcomes"]) == {"learned"}
    held = [t for t in trials if t["outcomes"]["learned"]["success"]]
    assert all(0.0 < t["outcomes"]["learned"]["margin_n"] <= 30.0 for t in held)  # the margin was measured
    # exograsp infer on a view of a novel sphere with the saved model, and on a missing model:
    # started now, they run beside the serial trials below and are judged after them
    from exograsp.experiment.train import observe
    from sim_backend.depth_camera import DepthCamera
    from sim_backend.objects import make_sphere

    cloud = observe(make_sphere(0.045), DepthCamera(), (0.01, 0.02), 0.3, random_state=1)
    np.save(tmp_path / "view.npy", cloud)
    inf, bad = (subprocess.Popen([sys.executable, "-m", "exograsp", "infer", str(tmp_path / "view.npy"), "--model",
                                  str(model), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
                for model, extra in ((out / "models" / "sphere", ["--json"]), (tmp_path / "nope", [])))
    # the same trials in this process, one at a time: the results do not depend on --jobs
    import shutil

    from exograsp.experiment.run import Progress, evaluate_category, test_objects
    from sim_backend.lift_test import LiftConfig

    serial_out = tmp_path / "serial"
    shutil.copytree(out / "models", serial_out / "models")
    cfg = ExperimentConfig(categories=("sphere",), n_test=2, quick=True, out=str(serial_out), jobs=1)
    serial = evaluate_category("sphere", test_objects("sphere", cfg), cfg, LiftConfig(margin=True, hold_s=2.0),
                               serial_out, Progress(2, False))
    for t, s in zip(trials, serial):
        assert t["pose"] == s.pose and set(t["outcomes"]) == set(s.outcomes)
        for v, o in t["outcomes"].items():
            assert (o["success"], o["failure"], o["lift_m"]) == (s.outcomes[v]["success"], s.outcomes[v]["failure"],
                                                                 s.outcomes[v]["lift_m"]), v
    report = (out / "report.md").read_text()
    assert "Lift success" in report and "paper" in report and (out / "synergy_variance.png").stat().st_size > 1000
    inf_out, inf_err = inf.communicate(timeout=300)
    assert inf.returncode == 0, inf_err[-2000:]
    plan = json.loads(inf_out.strip().splitlines()[-1])
    assert len(plan["channel_targets_rad"]) == 9 and len(plan["wrist_pos_m"]) == 3
    assert abs(plan["t_m"][0] - 0.01) < 0.02 and abs(plan["t_m"][1] - 0.02) < 0.02  # found where the sphere is
    _, bad_err = bad.communicate(timeout=300)
    assert bad.returncode == 2 and "nope" in bad_err
