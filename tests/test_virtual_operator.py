"""Virtual operator: posture data, program loading, firmness logic, reaction to feedback."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import uhex
from hardware.uhex_kinematics import HUMAN_LOWER_RAD, HUMAN_UPPER_RAD
from sim_backend.errors import PostureError, SimError
from sim_backend.postures.loader import PostureLibrary, load_program, program_names
from sim_backend.virtual_operator import VirtualOperator

DT = 1e-3
IDX_MCP = uhex.joint_index("Index_MCP_Flexion")


@pytest.fixture(scope="module")
def lib() -> PostureLibrary:
    return PostureLibrary()


def test_posture_files_cover_the_taxonomy_inside_human_ranges(lib):
    assert sorted(g.id for g in lib.grasps.values()) == list(range(1, 34))
    assert len(lib.feasible_grasps()) == 26
    assert len(lib.open) == 5
    for p in list(lib.grasps.values()) + list(lib.open.values()):
        assert p.q_rad.shape == (14,)
        assert np.all(p.q_rad >= HUMAN_LOWER_RAD - 1e-12) and np.all(p.q_rad <= HUMAN_UPPER_RAD + 1e-12), p.name
    sphere = lib.grasp(11)
    assert (sphere.name, sphere.type, sphere.opposition, sphere.thumb) == ("power_sphere", "power", "palm", "abducted")
    assert lib.grasp("feix_11_power_sphere") is sphere
    with pytest.raises(PostureError, match="valid: large_diameter"):
        lib.grasp("power_cube")


def _write(tmp_path, body: str):
    path = tmp_path / "bad.toml"
    path.write_text('units = "deg"\n[[grasp]]\nid = 1\nname = "x"\ntype = "power"\nopposition = "palm"\n'
                    'thumb = "abducted"\n' + body)
    return path


def test_posture_loader_rejects_bad_data_with_clear_errors(tmp_path):
    from sim_backend.postures.loader import load_posture_file

    full = {n: 10 for n in uhex.JOINT_NAMES}
    table = lambda d: "joints_deg = { " + ", ".join(f"{k} = {v}" for k, v in d.items()) + " }\n"  # noqa: E731
    assert load_posture_file(_write(tmp_path, table(full)), "grasp")["x"].q_rad[0] == pytest.approx(np.radians(10))
    with pytest.raises(PostureError, match="unknown joint names.*Index_DIP"):
        load_posture_file(_write(tmp_path, table({**full, "Index_DIP_Flexion": 3})), "grasp")
    with pytest.raises(PostureError, match="Index_PIP_Flexion = 150.0 deg is outside the human range"):
        load_posture_file(_write(tmp_path, table({**full, "Index_PIP_Flexion": 150})), "grasp")
    del full["Little_PIP_Flexion"]
    with pytest.raises(PostureError, match="missing joints.*Little_PIP"):
        load_posture_file(_write(tmp_path, table(full)), "grasp")
    path = tmp_path / "nofield.toml"
    path.write_text("[[grasp]]\nid = 1\nname = \"x\"\n")
    with pytest.raises(PostureError, match="missing fields.*type"):
        load_posture_file(path, "grasp")


def test_programs_load_and_bad_programs_are_rejected(tmp_path, lib):
    assert {"power_sphere", "glass_wrap", "taxonomy"} <= set(program_names())
    tax = load_program("taxonomy", lib)
    assert len(tax.steps) == 31
    with pytest.raises(PostureError, match="no program 'nope'; valid: .*power_sphere"):
        load_program("nope", lib)
    bad = tmp_path / "p.toml"
    bad.write_text('[[step]]\ngrasp = "power_sphere"\nclose_time = 2.0\n')
    with pytest.raises(PostureError, match="unknown keys.*close_time"):
        load_program(bad, lib)
    bad.write_text('[[step]]\ngrasp = "power_cube"\n')
    with pytest.raises(SimError, match="unknown Feix grasp"):
        load_program(bad, lib)


def _run(op: VirtualOperator, wall_rad: float | None, k_wall=4.0, until="hold", max_s=6.0):
    """Step the operator with a torque wall on the flexion joints beyond ``wall_rad``."""
    events = []
    for _ in range(int(max_s / DT)):
        tau = np.zeros(14)
        if wall_rad is not None:
            flex = np.array(["Flexion" in n for n in uhex.JOINT_NAMES])
            tau[flex] = -k_wall * np.maximum(op.q_rad[flex] - wall_rad, 0.0)
        op.step(DT, tau)
        events += op.pop_events()
        if op.phase == until:
            break
    return events


def test_fingers_stop_at_resistance_and_close_further_without_it(lib):
    wall = np.radians(25.0)
    free, blocked = VirtualOperator("power_sphere", library=lib), VirtualOperator("power_sphere", library=lib)
    ev_free = _run(free, None, until="release")
    ev_blocked = _run(blocked, wall)
    # with the wall: stopped near it, grasp firm; without: closed well past it, no firm grasp
    assert blocked.phase == "hold"
    assert blocked.q_rad[IDX_MCP] < wall + np.radians(5.0)
    assert free.q_rad[IDX_MCP] > wall + np.radians(15.0)
    assert "stable_grasp" in [e["kind"] for e in ev_blocked]
    assert "stable_grasp" not in [e["kind"] for e in ev_free]


def test_stable_grasp_needs_enough_felt_force(lib):
    weak = _run(VirtualOperator("power_sphere", library=lib), np.radians(25.0), k_wall=0.02, until="release")
    assert [e["kind"] for e in weak] == ["episode_start"]
    firm = _run(VirtualOperator("power_sphere", library=lib), np.radians(25.0), k_wall=4.0)
    sg = [e for e in firm if e["kind"] == "stable_grasp"][0]
    assert sg["felt_torque_nm"] >= 0.04
    assert sg["episode"] == 0 and sg["label"] == "feix_11_power_sphere" and sg["feix_id"] == 11


def test_event_sequence_redo_and_determinism(lib):
    def session(seed_wall):
        op = VirtualOperator("power_sphere", library=lib, t0_s=10.0)
        events = []
        while not op.done:
            flex = np.array(["Flexion" in n for n in uhex.JOINT_NAMES])
            tau = np.zeros(14)
            if seed_wall:
                tau[flex] = -4.0 * np.maximum(op.q_rad[flex] - np.radians(25.0), 0.0)
            op.step(DT, tau)
            events += op.pop_events()
        return events, op.q_rad.copy()

    events, q_end = session(True)
    kinds = [e["kind"] for e in events]
    assert kinds == ["episode_start", "stable_grasp", "episode_stop"] * 3
    assert [e["episode"] for e in events[::3]] == [0, 1, 2]
    assert all(e["outcome"] == "success" for e in events if e["kind"] == "episode_stop")
    assert events[0]["stamp_s"] == pytest.approx(10.0)
    stamps = [e["stamp_s"] for e in events]
    assert stamps == sorted(stamps)
    again, q_again = session(True)
    assert again == events and np.array_equal(q_end, q_again)
    # no resistance: each repetition fails and is redone once
    failed, _ = session(False)
    kinds = [e["kind"] for e in failed]
    assert kinds[:6] == ["episode_start", "episode_stop", "redo", "episode_start", "episode_stop", "episode_start"]
    assert failed[1]["outcome"] == "no_grasp"


def test_repetitions_vary_deterministically(lib):
    """``variation_deg`` changes each repetition's posture; the same seed gives the same ones."""
    def targets():
        op = VirtualOperator("power_sphere", library=lib)
        seen = []
        while not op.done and len(seen) < 3:
            op.step(DT, None)
            if op.phase == "approach" and (not seen or seen[-1][0] != op.episode):
                seen.append((op.episode, op._ep.target.copy()))
            op.pop_events()
        return [t for _, t in seen]

    a, b = targets(), targets()
    assert len(a) == 3
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    spread = np.degrees(np.abs(a[0] - a[1]))
    assert 0.0 < spread.max() < 8.0  # small, non-zero changes (std 1.5 deg)
    assert np.all(a[0] >= HUMAN_LOWER_RAD) and np.all(a[0] <= HUMAN_UPPER_RAD)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=14, max_size=14), st.booleans())
def test_posture_loader_round_trips_any_in_range_posture(tmp_path_factory, fractions, degrees):
    from sim_backend.postures.loader import load_posture_file

    q = HUMAN_LOWER_RAD + np.array(fractions) * (HUMAN_UPPER_RAD - HUMAN_LOWER_RAD)
    values = np.degrees(q) if degrees else q
    path = tmp_path_factory.mktemp("p") / "open.toml"
    path.write_text(f'units = "{"deg" if degrees else "rad"}"\n[[open]]\nid = 1\nname = "x"\n'
                    + f"joints_{'deg' if degrees else 'rad'} = {{ "
                    + ", ".join(f"{n} = {v!r}" for n, v in zip(uhex.JOINT_NAMES, values.tolist())) + " }\n")
    loaded = load_posture_file(path, "open")["x"].q_rad
    np.testing.assert_allclose(loaded, q, rtol=1e-12, atol=1e-12)


def test_open_configurations_are_marked_once_settled(lib, tmp_path):
    path = tmp_path / "open.toml"
    path.write_text('start = "relaxed"\n[[step]]\nopen = "spread"\napproach_s = 0.5\ntimeout_s = 1.0\n'
                    '[[step]]\nopen = "flat_hand"\napproach_s = 0.5\ntimeout_s = 1.0\n')
    op = VirtualOperator(load_program(path, lib), library=lib)
    events, q_marked = [], None
    while not op.done:
        # the second posture is shaken by an oscillating torque and never settles
        shake = 0.05 * np.sin(2 * np.pi * 5 * op.t_s) if op.episode == 1 else 0.0
        op.step(DT, np.full(14, shake))
        new = op.pop_events()
        if q_marked is None and any(e["kind"] == "stable_grasp" for e in new):
            q_marked = op.q_rad.copy()
        events += new
    kinds = [(e["kind"], e["label"]) for e in events]
    assert kinds[:3] == [("episode_start", "open_spread"), ("stable_grasp", "open_spread"),
                         ("episode_stop", "open_spread")]
    assert events[2]["outcome"] == "success"
    assert [e["outcome"] for e in events if e["kind"] == "episode_stop"][1] == "not_settled"
    assert "feix_id" not in events[1]
    # marked when the hand had reached the spread posture
    np.testing.assert_allclose(q_marked, lib.open_configuration("spread").q_rad, atol=np.radians(1.0))


def test_taxonomy_session_marks_all_31_postures_in_free_air(lib):
    """``require_force = false``: each posture is marked once reached, without an object."""
    op = VirtualOperator("taxonomy", library=lib)
    marks = {}
    while not op.done:
        op.step(DT, None)
        for e in op.pop_events():
            if e["kind"] == "stable_grasp":
                marks[e["label"]] = op.q_rad.copy()
            assert e["kind"] != "redo", e
    feasible = [g.label for g in lib.feasible_grasps()] + [o.label for o in lib.open.values()]
    assert sorted(marks) == sorted(feasible) and len(marks) == 31
    for label, q in marks.items():
        posture = lib.grasp(label) if label.startswith("feix") else lib.open_configuration(label)
        # the seeded variation is 1 deg std per joint: the mark is at the (varied) posture
        assert np.max(np.abs(np.degrees(q - posture.q_rad))) < 5.0, label
