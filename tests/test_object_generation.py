"""Object generation: each operation's planted effect, constraints, parts, determinism."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from learning.errors import GenerationError
from learning.object_generation import (
    OPERATIONS,
    Constraint,
    ObjectGenerator,
    Part,
    apply_operation,
    deform_object,
    max_extent,
    min_extent,
)
from sim_backend.mesh_geometry import is_closed
from sim_backend.objects import make_glass, make_sphere


@pytest.fixture
def box_points(rng):
    """Points in a box x in [-0.03, 0.03], y in [-0.02, 0.02], z in [0, 0.1], with its corners."""
    corners = np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.02, 0.02) for z in (0.0, 0.1)])
    inside = rng.uniform([-0.03, -0.02, 0.0], [0.03, 0.02, 0.1], size=(200, 3))
    return np.vstack([corners, inside])


@pytest.mark.parametrize("op, factors", [
    ("scale_global", (1.2, 1.2, 1.2)), ("scale_x", (1.2, 1, 1)), ("scale_y", (1, 1.2, 1)),
    ("scale_z", (1, 1, 1.2)), ("scale_xy", (1.2, 1.2, 1)), ("scale_xz", (1.2, 1, 1.2)), ("scale_yz", (1, 1.2, 1.2)),
])
def test_scale_operations_scale_the_named_extents(box_points, op, factors):
    out = apply_operation(box_points, op, 1.2)
    np.testing.assert_allclose(np.ptp(out, axis=0), np.ptp(box_points, axis=0) * np.array(factors), rtol=1e-12)
    assert out[:, 2].min() == pytest.approx(0.0, abs=1e-15)  # scaled about the bottom centre: stays on the table


def test_projective_xy_tapers_cross_sections_along_z(box_points):
    out = apply_operation(box_points, "projective_xy", 0.5)
    top = np.isclose(box_points[:, 2], 0.1)
    bottom = np.isclose(box_points[:, 2], 0.0)
    np.testing.assert_allclose(out[bottom], box_points[bottom], atol=1e-15)  # bottom unchanged
    np.testing.assert_allclose(out[top, :2], 1.5 * box_points[top, :2])  # top cross-section x 1.5
    np.testing.assert_allclose(out[top, 2], 0.1)  # height kept
    # projective: a straight edge stays straight
    edge = np.column_stack([np.full(11, 0.03), np.full(11, 0.02), np.linspace(0, 0.1, 11)])
    e = apply_operation(edge, "projective_xy", 0.5, ref_length_m=np.array([0.03, 0.02, 0.1]))
    d = e - e[0]
    assert np.linalg.matrix_rank(d, tol=1e-12) == 1


@pytest.mark.parametrize("op, plane, axis", [("projective_xz", (0, 2), 1), ("projective_yz", (1, 2), 0)])
def test_projective_xz_yz_taper_along_the_third_axis(box_points, op, plane, axis):
    out = apply_operation(box_points, op, -0.3)
    far = np.isclose(box_points[:, axis], box_points[:, axis].max())
    centre = np.array([0.0, 0.0, 0.0])
    other = [a for a in plane]
    np.testing.assert_allclose(out[far][:, other], centre[other] + 0.7 * box_points[far][:, other])
    np.testing.assert_allclose(out[far][:, axis], box_points[far][:, axis])


def test_unknown_operation_and_folding_activation(box_points):
    with pytest.raises(GenerationError, match="scale_global"):
        apply_operation(box_points, "twist", 1.0)
    with pytest.raises(GenerationError, match="> -1"):
        apply_operation(box_points, "projective_xy", -1.0)
    with pytest.raises(GenerationError, match="unknown operations"):
        Part("p", ("shear",), (1.0,))
    with pytest.raises(GenerationError, match="mean"):
        Part("p", ("scale_x",), (1.0, 2.0))
    assert len(OPERATIONS) == 10


def test_sequence_applies_in_order(box_points):
    gen = ObjectGenerator([Part("object", ("scale_z", "projective_xy"), (2.0, 0.5))])
    out = gen.apply(box_points, {"object": np.array([2.0, 0.5])})
    top = np.isclose(box_points[:, 2], 0.1)
    np.testing.assert_allclose(out[top, 2], 0.2)  # z doubled first, then the taper keeps the new height
    np.testing.assert_allclose(out[top, :2], 1.5 * box_points[top, :2])


def test_constraints_reject_out_of_bound_samples(box_points):
    part = Part("object", ("scale_global",), (1.0,), np.array([[0.3**2]]))
    gen = ObjectGenerator([part], [max_extent((0.07, 0.05, 0.12)), min_extent((0.05, 0.03, 0.08))])
    samples = gen.generate(box_points, 30, random_state=3)
    scales = np.array([a["object"][0] for _, a in samples])
    assert np.all((scales >= 5 / 6 - 1e-12) & (scales <= 7 / 6 + 1e-12))  # x extent 0.06 m within [0.05, 0.07]
    assert sum(gen.rejections_.values()) > 0  # a 0.3 std Gaussian exceeds them often
    for points, _ in samples:
        assert np.all(np.ptp(points, axis=0) <= [0.07, 0.05, 0.12])
    impossible = ObjectGenerator([part], [Constraint("never", lambda p: False)], max_tries=20)
    with pytest.raises(GenerationError, match="never"):
        impossible.sample(box_points, random_state=0)


def test_determinism_for_a_seed(box_points):
    part = Part("object", ("scale_x", "scale_z", "projective_xy"), (1.0, 1.0, 0.0), np.diag([0.01, 0.02, 0.01]))
    a = ObjectGenerator([part]).generate(box_points, 5, random_state=11)
    b = ObjectGenerator([part]).generate(box_points, 5, random_state=11)
    c = ObjectGenerator([part]).generate(box_points, 5, random_state=12)
    for (pa, _), (pb, _) in zip(a, b):
        np.testing.assert_array_equal(pa, pb)
    assert not np.allclose(a[0][0], c[0][0])


def test_gaussian_activations_have_the_configured_moments():
    cov = np.array([[0.04, 0.01], [0.01, 0.02]])
    part = Part("object", ("scale_x", "scale_y"), (1.0, 1.2), cov)
    rng = np.random.default_rng(0)
    draws = np.array([part.sample(rng) for _ in range(4000)])
    np.testing.assert_allclose(draws.mean(axis=0), [1.0, 1.2], atol=0.01)
    np.testing.assert_allclose(np.cov(draws.T), cov, atol=0.004)


def test_two_part_object_parts_deform_independently(rng):
    """A mug: body (cylinder points) scaled in z, handle scaled in x about its attachment point."""
    body = np.column_stack([rng.uniform(-0.04, 0.04, (300, 2)), rng.uniform(0, 0.1, 300)])
    handle = np.column_stack([rng.uniform(0.04, 0.07, 100), rng.uniform(-0.005, 0.005, 100), rng.uniform(0.02, 0.08, 100)])
    points = np.vstack([body, handle])
    labels = np.array(["body"] * 300 + ["handle"] * 100)
    gen = ObjectGenerator([
        Part("body", ("scale_z",), (1.0,), np.array([[0.01]])),
        Part("handle", ("scale_x",), (1.0,), np.array([[0.01]]), pivot_m=(0.04, 0.0, 0.05)),
    ])
    out = gen.apply(points, {"body": np.array([1.5]), "handle": np.array([2.0])}, labels)
    np.testing.assert_allclose(out[:300, :2], body[:, :2])
    np.testing.assert_allclose(out[:300, 2], 1.5 * body[:, 2])
    np.testing.assert_allclose(out[300:, 0], 0.04 + 2.0 * (handle[:, 0] - 0.04))
    np.testing.assert_allclose(out[300:, 1:], handle[:, 1:])
    sampled, acts = gen.sample(points, random_state=1, labels=labels)
    assert set(acts) == {"body", "handle"} and sampled.shape == points.shape


def test_deform_object_maps_mesh_and_collision_pieces():
    g = make_glass()
    gen = ObjectGenerator([Part("object", ("scale_xy", "scale_z", "projective_xy"), (1.0, 1.0, 0.0))])
    acts = {"object": np.array([1.1, 1.2, 0.2])}
    d = deform_object(g, gen, acts, "glass_big")
    assert d.name == "glass_big" and is_closed(d.faces)
    assert np.ptp(d.vertices_m[:, 2]) == pytest.approx(0.144)
    *wall, plate = d.collision
    np.testing.assert_allclose(wall[0].vertices_m, gen.apply(g.collision[0].vertices_m, acts, reference=g.vertices_m))
    assert d.mass_kg / g.mass_kg == pytest.approx(d.volume_m3() / g.volume_m3())
    s = deform_object(make_sphere(0.03), ObjectGenerator([Part("object", ("scale_global",), (1.0,))]),
                      {"object": np.array([1.5])})
    assert s.collision[0].size[0] == pytest.approx(0.045) and s.collision[0].pos_m[2] == pytest.approx(0.045)
    with pytest.raises(GenerationError, match="uniform scale"):
        deform_object(make_sphere(), ObjectGenerator([Part("object", ("scale_x",), (1.0,))]), {"object": [1.3]})


@settings(max_examples=60, deadline=None)
@given(
    op=st.sampled_from(["projective_xy", "projective_xz", "projective_yz"]),
    t=st.floats(-0.6, 1.5),
    a=st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
    b=st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
)
def test_projective_operations_keep_lines_straight(op, t, a, b):
    a, b = np.array(a) + [0, 0, 0.05], np.array(b) + [0, 0, 0.05]  # inside the reference box
    line = a + np.linspace(0.0, 1.0, 7)[:, None] * (b - a)
    ref = np.array([0.06, 0.06, 0.1])
    c = {"projective_xy": 2, "projective_xz": 1, "projective_yz": 0}[op]
    w = 1.0 + (1.0 / (1.0 + t) - 1.0) * line[:, c] / ref[c]
    if np.any(w <= 1e-6):  # the map would fold the model: refused, never silently wrong
        with pytest.raises(GenerationError, match="folds"):
            apply_operation(line, op, t, ref_length_m=ref)
        return
    out = apply_operation(line, op, t, ref_length_m=ref)
    d = out - out[0]
    scale = max(np.linalg.norm(d, axis=1).max(), 1e-12)
    assert np.linalg.svd(d / scale, compute_uv=False)[1] < 1e-9  # rank 1: collinear


def test_latin_hypercube_covers_every_quantile_stratum_once():
    """n instances of a stratified design: each activation has exactly one draw in each of its n
    quantile strata (checked with the Gaussian's own CDF, independent of the sampler), with the
    configured correlation respected through cov^1/2; random draws cluster (fail the check)."""
    from scipy.stats import norm

    cov = np.diag([0.04, 0.01])
    part = Part("object", ("scale_x", "scale_y"), (1.0, 1.2), cov)
    gen = ObjectGenerator([part])
    rng = np.random.default_rng(3)
    n = 12
    draws = np.array([gen.sample_activations(rng, s, n)["object"] for s in gen.latin_hypercube(n, rng)])
    strata = np.floor(norm.cdf((draws - [1.0, 1.2]) / np.sqrt(np.diag(cov))) * n).astype(int)
    for k in range(2):
        assert sorted(strata[:, k]) == list(range(n))
    random = np.array([part.sample(np.random.default_rng(5)) for _ in range(1)] +
                      [part.sample(rng) for _ in range(n - 1)])
    rs = np.floor(norm.cdf((random - [1.0, 1.2]) / np.sqrt(np.diag(cov))) * n).astype(int)
    assert any(sorted(rs[:, k]) != list(range(n)) for k in range(2))  # the check can fail
