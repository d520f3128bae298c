"""The SVH model files: generated from one description, consistent between pinocchio and
MuJoCo, couplings that hold, scenes that step without MuJoCo warnings."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hardware import svh
from sim_backend import svh_model
from sim_backend.scene import build_scene_xml

TIPS = [f"Right_Hand_{f}_tip" for f in svh_model.FINGERS]


def test_committed_files_equal_the_generator_output():
    for name, text in svh_model.model_files().items():
        committed = (svh_model.MODEL_DIR / name).read_text()
        assert committed == text, f"{name} drifted: run python -m sim_backend.svh_model"


def test_names_ranges_couplings_and_frames_in_both_files():
    m = mujoco.MjModel.from_xml_path(str(svh_model.mjcf_path()))
    names = [m.joint(i).name for i in range(m.njnt)]
    assert sorted(names) == sorted(svh.JOINT_FULL_NAMES)
    upper = svh.joint_upper_rad()
    for i, name in enumerate(svh.JOINT_FULL_NAMES):
        np.testing.assert_allclose(m.joint(name).range, [0.0, upper[i]], atol=1e-6)
    assert [m.actuator(i).name for i in range(m.nu)] == list(svh.CHANNEL_FULL_NAMES)
    for i in range(m.nu):  # each motor drives its channel's master joint
        assert m.joint(m.actuator_trnid[i, 0]).name == svh.CHANNEL_FULL_NAMES[i]
    for site in TIPS + ["Right_Hand_flange"]:
        assert m.site(site).id >= 0

    root = ET.parse(svh_model.urdf_path()).getroot()
    revolute = {j.get("name"): j for j in root.iter("joint") if j.get("type") == "revolute"}
    assert sorted(revolute) == sorted(svh.JOINT_FULL_NAMES)
    mimics = {n: (j.find("mimic").get("joint"), float(j.find("mimic").get("multiplier")))
              for n, j in revolute.items() if j.find("mimic") is not None}
    assert mimics == {svh.full_name(mm.joint): (svh.full_name(mm.master), mm.multiplier) for mm in svh.MIMICS}
    links = {link.get("name") for link in root.iter("link")}
    assert set(TIPS + ["Right_Hand_flange"]) <= links


def test_every_link_has_collision_geometry_and_plausible_inertia():
    m = mujoco.MjModel.from_xml_path(str(svh_model.mjcf_path()))
    for b in range(1, m.nbody):
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_contype[g] != 0]
        assert geoms, f"body {m.body(b).name} has no collision geom"
        assert {int(m.geom_type[g]) for g in geoms} <= {int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_BOX)}
        assert np.all(m.body_inertia[b] > 0)
    for f in ("index", "middle", "ring", "pinky", "thumb"):
        assert m.body(f"Right_Hand_{f}_distal").mass[0] == pytest.approx(0.02)
    assert 0.8 < m.body_subtreemass[1] < 1.5  # the SVH weighs about 1.3 kg


def _urdf_coupling() -> tuple[list[str], dict[str, tuple[str, float]]]:
    root = ET.parse(svh_model.urdf_path()).getroot()
    mimic = {}
    for j in root.iter("joint"):
        tag = j.find("mimic")
        if tag is not None:
            mimic[j.get("name")] = (tag.get("joint"), float(tag.get("multiplier")))
    return mimic


def test_pinocchio_and_mujoco_agree_on_fingertips(rng):
    """200 random channel configurations; pinocchio couples through the URDF's mimic tags,
    MuJoCo through the MJCF's equality polycoef: fingertips agree to < 0.5 mm."""
    pm = pin.buildModelFromUrdf(str(svh_model.urdf_path()))
    pd = pm.createData()
    mimic = _urdf_coupling()
    mm = mujoco.MjModel.from_xml_path(str(svh_model.mjcf_path()))
    md = mujoco.MjData(mm)
    worst = 0.0
    for _ in range(200):
        q9 = rng.uniform(svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)
        channel = dict(zip(svh.CHANNEL_FULL_NAMES, q9))
        q_pin = np.zeros(pm.nq)
        for jid in range(1, pm.njoints):
            name = pm.names[jid]
            master, k = mimic.get(name, (name, 1.0))
            q_pin[pm.joints[jid].idx_q] = k * channel[master]
        pin.framesForwardKinematics(pm, pd, q_pin)
        md.qpos[:] = 0.0
        for c, v in channel.items():
            md.qpos[mm.joint(c).qposadr[0]] = v
        for e in range(mm.neq):  # q1 = c0 + c1 q2
            j1, j2 = mm.eq_obj1id[e], mm.eq_obj2id[e]
            md.qpos[mm.jnt_qposadr[j1]] = mm.eq_data[e, 0] + mm.eq_data[e, 1] * md.qpos[mm.jnt_qposadr[j2]]
        mujoco.mj_kinematics(mm, md)
        for tip in TIPS:
            p_pin = pd.oMf[pm.getFrameId(tip)].translation
            worst = max(worst, float(np.linalg.norm(p_pin - md.site(tip).xpos)))
    assert worst < 5e-4, f"fingertips differ by {worst * 1e3:.3f} mm"


def _drive(m, d, targets, seconds, kt, kp, kd):
    """The SVH cascade inline (a test double of nothing: plain PD + current clipping)."""
    qa = [m.joint(c).qposadr[0] for c in svh.CHANNEL_FULL_NAMES]
    va = [m.joint(c).dofadr[0] for c in svh.CHANNEL_FULL_NAMES]
    for _ in range(int(round(seconds / m.opt.timestep))):
        i = np.clip(kp * (targets - d.qpos[qa]) - kd * d.qvel[va], -svh.CURRENT_LIMIT_A, svh.CURRENT_LIMIT_A)
        d.ctrl[:] = kt * i
        mujoco.mj_step(m, d)


def test_mimic_joints_follow_their_multiplier_after_settling(rng):
    from sim_backend.sim_hand import SimHandConfig

    c = SimHandConfig()
    kt, kp, kd = (np.asarray(x) for x in (c.torque_constant_nm_per_a, c.kp_a_per_rad, c.kd_a_s_per_rad))
    m = mujoco.MjModel.from_xml_path(str(svh_model.mjcf_path()))
    d = mujoco.MjData(m)
    m.opt.gravity[:] = (0.0, -9.81, 0.0)  # palm down: gravity loads every coupling
    worst = 0.0
    for _ in range(5):
        targets = rng.uniform(svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)
        _drive(m, d, targets, 0.8, kt, kp, kd)
        for mim in svh.MIMICS:
            q_mimic = d.qpos[m.joint(svh.full_name(mim.joint)).qposadr[0]]
            q_master = d.qpos[m.joint(svh.full_name(mim.master)).qposadr[0]]
            worst = max(worst, abs(q_mimic - mim.multiplier * q_master))
    assert worst < 1e-3, f"a mimic joint is {worst:.2e} rad off its coupling"


def _scene_models():
    from sim_backend.objects import make_glass, make_sphere

    yield "svh.xml", mujoco.MjModel.from_xml_path(str(svh_model.mjcf_path()))
    yield "scene.xml", mujoco.MjModel.from_xml_path(str(svh_model.scene_path()))
    for name, obj in (("grasp/none", None), ("grasp/sphere", make_sphere()), ("grasp/glass", make_glass())):
        yield name, mujoco.MjModel.from_xml_string(build_scene_xml(obj))


def test_every_scene_steps_two_seconds_without_warnings(rng):
    from sim_backend.sim_hand import SimHandConfig

    c = SimHandConfig()
    kt, kp, kd = (np.asarray(x) for x in (c.torque_constant_nm_per_a, c.kp_a_per_rad, c.kd_a_s_per_rad))
    for name, m in _scene_models():
        d = mujoco.MjData(m)
        for _ in range(10):  # a new random target every 0.2 s
            _drive(m, d, rng.uniform(svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD), 0.2, kt, kp, kd)
        counts = {mujoco.mjtWarning(i).name: w.number for i, w in enumerate(d.warning) if w.number}
        assert not counts, f"{name}: MuJoCo warnings {counts}"
        assert np.all(np.isfinite(d.qpos))


def test_the_thumb_stays_clear_of_the_palm_over_its_whole_range():
    """Collision pairs added for the check (explicit pairs, excluded ones included): thumb
    phalanges vs both palm boxes, opposition × flexion on a 6 × 6 grid up to the limits."""
    thumb = [f"Right_Hand_thumb_{p}_col0" for p in ("proximal", "middle", "distal")]
    palm = ["Right_Hand_base_link_col0", "Right_Hand_palm_e2_col0"]
    pairs = "\n".join(f'<pair geom1="{a}" geom2="{b}" margin="0.001"/>' for a in thumb for b in palm)
    xml = svh_model.mjcf_text().replace("  <equality>", f"  <contact>\n{pairs}\n  </contact>\n  <equality>")
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    coupling = svh.coupling_matrix()
    adr = [m.joint(n).qposadr[0] for n in svh.JOINT_FULL_NAMES]
    for opp in np.linspace(0.0, 1.0, 6):
        for flex in np.linspace(0.0, 1.0, 6):
            q9 = np.zeros(svh.N_CHANNELS)
            q9[0], q9[1] = flex * svh.CHANNEL_UPPER_RAD[0], opp * svh.CHANNEL_UPPER_RAD[1]
            d.qpos[adr] = coupling @ q9
            mujoco.mj_forward(m, d)
            ids = {m.geom(n).id for n in thumb + palm}
            depth = min((c.dist for c in d.contact[: d.ncon] if {c.geom1, c.geom2} <= ids), default=1.0)
            assert depth > 0.0, f"thumb in the palm by {-depth * 1e3:.1f} mm at opposition {opp:.1f}, flexion {flex:.1f}"
