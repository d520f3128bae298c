"""The taxonomy demonstrations: the posture -> object table, the object placement, and the
set regenerated end to end (demos taxonomy -> export -> synergies fit / report)."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pyarrow.parquet as pq
import pytest

from exograsp.demos import (
    MIN_RADIUS_M,
    DemoObject,
    load_objects,
    placement,
    taxonomy_steps,
)
from hardware import svh
from sim_backend import cli as sim_cli
from sim_backend.hand_pose import HandPose
from sim_backend.scene import SceneConfig

#: Recorded channel positions at the mark vs the posture file mapped to the hand [deg]:
#: open configurations in free air reach the posture (variation 1 deg + tracking); on an
#: object the object stops the fingers before the posture, and the fingers' self-collision
#: stops the finger spread (see docs/synergies.md, Demonstrations).
FREE_AIR_TOL_DEG = 3.0
GRASP_TOL_DEG = 25.0


def test_every_feasible_grasp_of_the_taxonomy_has_an_object():
    library, program, steps = taxonomy_steps()
    objects = load_objects()
    grasps = {s.grasp for s in program.steps if s.grasp}
    assert len(grasps) == 26 and len(steps) == 31
    assert set(objects) == grasps  # every grasp on an object, nothing else
    assert {g.name for g in library.feasible_grasps()} == grasps
    assert all(o.kind in ("sphere", "cylinder") for o in objects.values())


def test_only_selects_by_name_label_or_id_and_rejects_unknown():
    _, _, steps = taxonomy_steps(["tip_pinch", "feix_11_power_sphere", "1", "open_spread"])
    assert [s.grasp or s.open for s in steps] == ["large_diameter", "power_sphere", "tip_pinch", "spread"]
    with pytest.raises(Exception, match="no taxonomy posture"):
        taxonomy_steps(["lateral"])  # infeasible on the SVH: not in the program


def test_tips_object_is_centred_between_the_fingertips_and_touches_them():
    """The world pose the wrist takes (grasp_wrist_pos_m with the offset), transformed back
    into the hand frame, puts the object's centre at the tips' centroid."""
    q = np.radians([10, 40, 30, 20, 30, 20, 20, 20, 10])
    spec = DemoObject(kind="sphere", place="tips", fingers=("thumb", "index"), stand_m=0.06)
    obj, offset = placement(spec, q)
    pose = HandPose().set(q)
    tips = np.array([pose.tip_m("thumb"), pose.tip_m("index")])
    table = SceneConfig().table_top_z_m
    wrist = sim_cli.grasp_wrist_pos_m(obj, table, offset)
    r = obj.params["radius_m"]
    centre_world = np.array([0.0, 0.0, table + 0.06 + r])
    centre_hand = sim_cli.PALM_DOWN_R.T @ (centre_world - wrist)
    np.testing.assert_allclose(centre_hand, tips.mean(axis=0), atol=1e-9)
    reach = np.linalg.norm(tips - tips.mean(axis=0), axis=1).mean()
    assert r > MIN_RADIUS_M and r == pytest.approx(reach - (0.0095 + 0.0085) / 2)  # finger surfaces touch it


def test_palm_object_keeps_the_smoke_grasp_pose():
    obj, offset = placement(DemoObject(kind="cylinder", params={"radius_m": 0.03, "height_m": 0.1, "lying": True},
                                       offset_m=(0.0, 0.0, 0.01)), np.zeros(9))
    np.testing.assert_allclose(offset, (0.0, 0.0, 0.01))
    assert obj.params["lying"] is True
    assert placement(DemoObject(), np.zeros(9)) == (None, pytest.approx(np.zeros(3)))


def _cli(*args, timeout=900):
    p = subprocess.run([sys.executable, "-m", "exograsp", *map(str, args)], capture_output=True, text=True, check=False,
                       timeout=timeout)
    assert p.returncode == 0, f"exograsp {' '.join(map(str, args))} failed:\n{p.stdout}\n{p.stderr}"
    return p.stdout


@pytest.mark.slow
def test_demonstration_set_end_to_end(tmp_path):
    """demos taxonomy (4 postures: two open configurations in free air, two power grasps on
    their objects) -> export -> synergies fit -> report."""
    from sklearn.decomposition import PCA

    rec, demo = tmp_path / "rec", tmp_path / "demo"
    only = ["flat_hand", "spread", "power_sphere", "ring"]
    summary = json.loads(_cli("demos", "taxonomy", "--out", rec, "--lockstep", "--only", *only, "--json"))
    assert summary["marked"] == summary["postures"] == 4, summary
    reach = json.loads((rec / "reach.json").read_text())["postures"]
    _cli("export", rec, "--out", demo)
    table = pq.read_table(demo / "demonstrations.parquet")
    labels = table.column("label").to_pylist()
    assert sorted(labels) == sorted(r["label"] for r in reach) == sorted(
        ["open_flat_hand", "open_spread", "feix_11_power_sphere", "feix_31_ring"])
    Q = np.asarray(table.column("channel_q_rad").to_pylist())
    for label, q, src in zip(labels, Q, table.column("source_file").to_pylist()):
        r = next(r for r in reach if r["label"] == label)
        assert src == r["recording"] and label in src  # one recording per posture, named by it
        np.testing.assert_allclose(q, r["q_rad"], atol=1e-12)  # reach.json holds the recorded values
        err_deg = np.degrees(np.abs(q - np.asarray(r["q_target_rad"])))
        tol = FREE_AIR_TOL_DEG if label.startswith("open_") else GRASP_TOL_DEG
        assert err_deg.max() <= tol, f"{label}: |q - q*| = {err_deg.round(1)} deg"
    # the grasps were marked by force: a contact current on at least two channels
    currents = np.abs(np.asarray(table.column("channel_current_a").to_pylist()))
    for label, i in zip(labels, currents):
        if label.startswith("feix_"):
            assert np.sum(i > 0.1 * svh.CURRENT_LIMIT_A) >= 2, f"{label}: currents {i.round(2)} A"

    fit = json.loads(_cli("synergies", "fit", demo, "--out", tmp_path / "syn.npz", "--n-components", 2, "--json"))
    ref = PCA().fit(Q)
    assert fit["n_postures"] == 4 and sorted(fit["labels"]) == sorted(labels)
    np.testing.assert_allclose(fit["explained_variance_ratio"][:3], np.cumsum(ref.explained_variance_ratio_)[:3],
                               atol=1e-6)
    for l in (1, 2):
        pca = PCA(n_components=l).fit(Q)
        rms = np.sqrt(np.mean((Q - pca.inverse_transform(pca.transform(Q))) ** 2))
        assert fit["reconstruction_error_rad"][l - 1] == pytest.approx(rms, abs=1e-6)

    out = tmp_path / "report"
    _cli("synergies", "report", tmp_path / "syn.npz", "--out", out)
    page = (out / "README.md").read_text()
    assert "78 %" in page and "90 %" in page and "synergy_2.png" in page and "synergy_3.png" not in page
    from PIL import Image

    for name in ("scree.png", "synergy_1.png", "synergy_2.png"):
        img = np.asarray(Image.open(out / name).convert("L"), dtype=float)
        assert img.std() > 10, f"{name} is blank"
    # the -2 sigma and +2 sigma hands differ (the pictures show the synergy moving the hand)
    img = np.asarray(Image.open(out / "synergy_1.png").convert("L"), dtype=float)
    w = img.shape[1] // 3
    assert np.abs(img[:, :w] - img[:, 2 * w: 3 * w]).mean() > 2


def test_spec_object_cylinder_on_a_stand_with_an_offset():
    """scenario.object: the cylinder kind, its stand and the grasp offset reach the wrist approach."""
    from exograsp.sim_scenario import WristApproach
    from exograsp.spec import SpecError
    from exograsp.spec_io import load_spec
    from hardware.clock import SimClock

    o = load_spec(values={"scenario.object.name": "cylinder", "scenario.object.radius_m": 0.02,
                          "scenario.object.height_m": 0.1, "scenario.object.lying": True,
                          "scenario.object.stand_m": 0.06, "scenario.object.offset_m": [0.0, 0.0, 0.01]}).scenario.object
    a = WristApproach.for_object(o, SimClock(), 0.5)
    assert a.obj.params == {"radius_m": 0.02, "height_m": 0.1, "lying": True, "stand_m": 0.06}
    plain = WristApproach.for_object(replace(o, offset_m=()), SimClock(), 0.5)
    # the offset moves the hand's grasp point by +1 cm along the fingers: the wrist 1 cm back (world -x)
    np.testing.assert_allclose(a.grasp_pos_m - plain.grasp_pos_m, (-0.01, 0.0, 0.0), atol=1e-12)
    assert load_spec(values={"scenario.object.name": "none"}).scenario.object.params() == {"friction": 1.0}
    with pytest.raises(SpecError, match="offset_m"):
        load_spec(values={"scenario.object.offset_m": [0.0, 0.01]})


@pytest.mark.slow
def test_demos_in_real_time_record_the_posture(tmp_path):
    """Without --lockstep: the same posture through node processes on loopback Zenoh."""
    summary = json.loads(_cli("demos", "taxonomy", "--out", tmp_path, "--only", "flat_hand", "--json"))
    assert summary["marked"] == summary["postures"] == 1, summary
    (run,) = json.loads((tmp_path / "reach.json").read_text())["postures"]
    assert run["label"] == "open_flat_hand" and (tmp_path / run["recording"]).exists()
    assert run["max_error_deg"] <= FREE_AIR_TOL_DEG
