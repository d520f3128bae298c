"""Mesh, point-cloud and shape-space files that lie, end early or hold garbage: clear errors.

Each case is a finding of issue 14 that passed silently (or took gigabytes) before."""

from __future__ import annotations

import resource
import struct
import time

import numpy as np
import pytest

from exograsp.cli import main
from learning.errors import PointCloudError, ShapeSpaceError
from learning.point_clouds import check_extent, limit_points, read_point_cloud
from learning.shape_space import ShapeSpace, ShapeSpaceConfig
from sim_backend.errors import SimError
from sim_backend.objects import read_mesh
from tests.test_shape_space import ellipsoid_cloud


def _ply_header(n: int, fmt: str = "binary_little_endian", faces: int = 0) -> bytes:
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {n}", "property float x", "property float y",
             "property float z"]
    if faces:
        lines += [f"element face {faces}", "property list uchar int vertex_indices"]
    return ("\n".join(lines + ["end_header"]) + "\n").encode()


def _ply(path, points, fmt="binary_little_endian"):
    pts = np.asarray(points, np.float32)
    body = pts.tobytes() if fmt != "ascii" else "".join(f"{x} {y} {z}\n" for x, y, z in pts).encode()
    path.write_bytes(_ply_header(len(pts), fmt) + body)
    return path


@pytest.fixture
def cloud() -> np.ndarray:
    return ellipsoid_cloud((0.03, 0.03, 0.05), n=400)


def test_a_good_ply_still_reads_exactly(tmp_path, cloud):
    for fmt in ("binary_little_endian", "ascii"):
        got = read_point_cloud(_ply(tmp_path / f"{fmt}.ply", cloud, fmt))
        np.testing.assert_allclose(got, cloud, atol=1e-6)


def test_header_only_ply_is_refused_not_read_as_uninitialised_memory(tmp_path):
    path = tmp_path / "h.ply"
    path.write_bytes(_ply_header(531))
    with pytest.raises(PointCloudError, match=r"declares 531 vertex \(6372 bytes\) but the file has only 0 bytes"):
        read_point_cloud(path)


@pytest.mark.parametrize("fmt, cut", [("binary_little_endian", 100), ("ascii", 10)])
def test_truncated_ply_is_refused(tmp_path, cloud, fmt, cut):
    path = _ply(tmp_path / "t.ply", cloud, fmt)
    path.write_bytes(path.read_bytes()[: -cut * (12 if fmt != "ascii" else 30)])
    with pytest.raises(PointCloudError, match="truncated or corrupt"):
        read_point_cloud(path)


def test_a_70_byte_ply_declaring_1e8_vertices_costs_no_memory_and_no_time(tmp_path):
    path = tmp_path / "liar.ply"
    path.write_bytes(_ply_header(100_000_000) + b"\0" * 12)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    with pytest.raises(PointCloudError, match="declares 100000000 vertex"):
        read_point_cloud(path)
    assert time.perf_counter() - t0 < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 100_000  # kB: < 100 MB more


def test_pcd_and_stl_headers_are_checked_too(tmp_path, cloud):
    pcd = tmp_path / "c.pcd"
    header = ("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 400\nHEIGHT 1\n"
              "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 400\nDATA binary\n").encode()
    pcd.write_bytes(header + cloud.astype(np.float32).tobytes())
    np.testing.assert_allclose(read_point_cloud(pcd), cloud, atol=1e-6)
    pcd.write_bytes(header + cloud.astype(np.float32).tobytes()[:1000])
    with pytest.raises(PointCloudError, match="declares 400 points"):
        read_point_cloud(pcd)
    stl = tmp_path / "m.stl"
    stl.write_bytes(b"\0" * 80 + struct.pack("<I", 1000) + b"\0" * 50)
    with pytest.raises(SimError, match="declares 1000 triangles"):
        read_mesh(stl)
    obj_ply = tmp_path / "faces.ply"
    obj_ply.write_bytes(_ply_header(3, faces=1) + np.zeros(9, np.float32).tobytes())  # the face is missing
    with pytest.raises(SimError, match="1 face"):
        read_mesh(obj_ply)


def test_nan_points_and_wrong_units_are_refused(tmp_path, cloud):
    bad = cloud.copy()
    bad[7] = np.nan
    with pytest.raises(PointCloudError, match="1 of 400 points have NaN/inf"):
        read_point_cloud(_ply(tmp_path / "n.ply", bad, "ascii"))
    with pytest.raises(PointCloudError, match=r"mm\? use --scale 0.001"):
        check_extent(cloud * 1000.0, "mm.ply")
    check_extent(cloud, "m.ply")


def test_too_many_points_are_subsampled_deterministically_in_bounded_memory(tmp_path, cloud):
    many = np.random.default_rng(1).random((300_000, 3)) * 0.1
    np.save(tmp_path / "many.npy", many)
    a = read_point_cloud(tmp_path / "many.npy", max_points=1000)
    b = read_point_cloud(tmp_path / "many.npy", max_points=1000)
    assert a.shape == (1000, 3) and np.array_equal(a, b)
    assert np.isin(a[:, 0], many[:, 0]).all()  # a subset, not new points
    assert limit_points(cloud, None, "x") is cloud


def test_npy_files_empty_wrong_shape_or_pickled_are_one_line_errors(tmp_path):
    (tmp_path / "empty.npy").write_bytes(b"")
    np.save(tmp_path / "flat.npy", np.zeros((5, 2)))
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    for name, message in [("empty.npy", "cannot read it as a .npy"), ("flat.npy", r"expected an \(N, 3\) array"),
                          ("obj.npy", "cannot read it as a .npy")]:
        with pytest.raises(PointCloudError, match=message):
            read_point_cloud(tmp_path / name)


@pytest.fixture(scope="module")
def space_file(tmp_path_factory):
    clouds = [ellipsoid_cloud((a, a, c), n=150, seed=i)
              for i, (a, c) in enumerate([(0.03, 0.05), (0.04, 0.05), (0.03, 0.07), (0.05, 0.06)])]
    config = ShapeSpaceConfig(latent_dim=2, canonical_points=100, training_points=150, max_iterations=50)
    space = ShapeSpace(config).fit(clouds[0], clouds)
    return space.save(tmp_path_factory.mktemp("space") / "s.npz")


def test_shapespace_commands_refuse_garbage_clouds_and_nan_spaces(tmp_path, space_file, capsys, cloud):
    (tmp_path / "empty.npy").write_bytes(b"")
    (tmp_path / "h.ply").write_bytes(_ply_header(531))
    np.save(tmp_path / "mm.npy", cloud * 1000)
    for view, message in [("empty.npy", "cannot read it as a .npy"), ("h.ply", "truncated"), ("mm.npy", "--scale")]:
        assert main(["shapespace", "infer", str(space_file), str(tmp_path / view), "--out", str(tmp_path / "r.ply")]) == 1
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err, err
        assert not (tmp_path / "r.ply").exists()
    with np.load(space_file) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["components"] = arrays["components"].copy()
    arrays["components"][0, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(ShapeSpaceError, match="NaN or infinite values in components"):
        ShapeSpace.load(tmp_path / "nan.npz")
    np.save(tmp_path / "ok.npy", cloud)
    assert main(["shapespace", "infer", str(tmp_path / "nan.npz"), str(tmp_path / "ok.npy"), "--out",
                 str(tmp_path / "r.ply")]) == 1
    assert "NaN" in capsys.readouterr().err


def test_build_from_a_folder_with_a_header_only_ply_fails(tmp_path, cloud, capsys):
    folder = tmp_path / "models"
    folder.mkdir()
    for i in range(3):
        _ply(folder / f"good{i}.ply", cloud * (1 + 0.1 * i))
    (folder / "hollow.ply").write_bytes(_ply_header(531))
    assert main(["shapespace", "build", "--from", str(folder), "--out", str(tmp_path / "s.npz")]) == 1
    assert "hollow.ply" in capsys.readouterr().err and not (tmp_path / "s.npz").exists()
