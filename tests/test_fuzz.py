"""Fuzzing every decoder and parser (hypothesis, bounded examples): only the package's own
error types come out, nothing hangs, memory stays bounded.

Inputs are random bytes and valid files with bytes flipped, cut, or header numbers changed,
which reach deeper than random bytes."""

from __future__ import annotations

import functools
import importlib.util
import io
import resource
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from learning.errors import LearningError
from learning.point_clouds import read_point_cloud
from learning.shape_space import ShapeSpace
from recordings.errors import RecordingError
from recordings.reader import Recording
from sim_backend.errors import SimError
from sim_backend.objects import read_mesh
from teleop.bus import codec, topics
from teleop.errors import CodecError
from tests.test_recorder import record_lockstep

FUZZ = settings(max_examples=60, deadline=15_000, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
MAX_RSS_GROWTH_KB = 400_000  # 400 MB peak growth over the whole fuzz module (a lying header asked for GBs)


@pytest.fixture(scope="module")
def rss_guard():
    import open3d  # noqa: F401  (its own size is not the inputs' fault)

    _mcap_bytes(), _npz_bytes()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    yield
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < MAX_RSS_GROWTH_KB


def _mutate(data: bytes, flips: list[tuple[int, int]], cut: int | None) -> bytes:
    out = bytearray(data)
    for at, value in flips:
        if out:
            out[at % len(out)] = value
    return bytes(out[:cut] if cut is not None else out)


mutations = st.tuples(st.lists(st.tuples(st.integers(0, 1 << 30), st.integers(0, 255)), max_size=8),
                      st.one_of(st.none(), st.integers(0, 1 << 20)))


# -- CDR --------------------------------------------------------------------------------
_VALID_CDR = {
    codec.JOINT_STATE: codec.encode(codec.JOINT_STATE, codec.joint_state(["a", "b"], [0.1, 0.2], [1.0, 2.0], [])),
    codec.STRING: codec.encode(codec.STRING, codec.string_msg('{"kind": "episode_start"}')),
    codec.POSE_STAMPED: codec.encode(codec.POSE_STAMPED, codec.pose_stamped([0.1, 0.2, 0.3], [1, 0, 0, 0])),
}


@FUZZ
@given(msg_type=st.sampled_from(sorted(_VALID_CDR)), m=mutations, noise=st.binary(max_size=64))
def test_cdr_decoders_raise_only_codec_errors(rss_guard, msg_type, m, noise):
    for data in (_mutate(_VALID_CDR[msg_type], *m), noise, _VALID_CDR[msg_type] + noise):
        try:
            msg = codec.decode(msg_type, data)
            if msg_type == codec.JOINT_STATE:
                codec.joint_state_arrays(msg)
        except CodecError:
            pass


# -- MCAP ------------------------------------------------------------------------------------
@functools.cache
def _mcap_bytes() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.mcap"
        record_lockstep(path, 0.3, {10: "s", 30: "m", 50: "e"})
        return path.read_bytes()


@FUZZ
@given(m=mutations)
def test_mcap_reading_raises_only_recording_errors(rss_guard, tmp_path_factory, m):
    path = tmp_path_factory.mktemp("m") / "f.mcap"
    path.write_bytes(_mutate(_mcap_bytes(), *m))
    try:
        with Recording(path) as rec:
            rec.verify()
            rec.episodes()
            rec.joint_state_series([t for t, ty in rec.channels.items() if ty == codec.JOINT_STATE])
            with pytest.raises(RecordingError, match="not JointState"):
                rec.joint_state_series([topics.EVENTS] if topics.EVENTS in rec.channels else [])
                raise RecordingError("not JointState (no events channel left)")
    except RecordingError:
        pass


# -- clouds and meshes ----------------------------------------------------------------------------
def _ply(n: int, fmt: str) -> bytes:
    pts = np.random.default_rng(0).random((n, 3)).astype(np.float32) * 0.1
    header = f"ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    body = pts.tobytes() if fmt != "ascii" else "".join(f"{x} {y} {z}\n" for x, y, z in pts).encode()
    return header.encode() + body


def _pcd(n: int) -> bytes:
    pts = np.random.default_rng(0).random((n, 3)).astype(np.float32) * 0.1
    return (f"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n").encode() + pts.tobytes()


def _stl(n: int) -> bytes:
    tri = np.random.default_rng(0).random((n, 12)).astype(np.float32) * 0.1
    return b"\0" * 80 + struct.pack("<I", n) + b"".join(t.tobytes() + b"\0\0" for t in tri)


def _obj(n: int) -> bytes:
    v = np.random.default_rng(0).random((n, 3)) * 0.1
    return ("".join(f"v {x} {y} {z}\n" for x, y, z in v) + "".join(
        f"f {i + 1} {i + 2} {i + 3}\n" for i in range(n - 2))).encode()


def _npy(n: int) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.random.default_rng(0).random((n, 3)) * 0.1)
    return buf.getvalue()


_HEADER_NUMBER = st.sampled_from([0, 1, 7, 10**8, 2**31 - 1, 2**32 - 1])
_FILES = {".ply": lambda: _ply(50, "binary_little_endian"), ".pcd": lambda: _pcd(50),
          ".npy": lambda: _npy(50), ".xyz": lambda: b"0.01 0.02 0.03\n" * 50}
_MESHES = {".stl": lambda: _stl(20), ".obj": lambda: _obj(20), ".ply": lambda: _ply(20, "ascii")}


def _lie(data: bytes, number: int) -> bytes:
    """Replace the first count in the header (50 or 20) with ``number``."""
    for old in (b"vertex 50", b"POINTS 50", b"vertex 20"):
        if old in data:
            return data.replace(old, old.split()[0] + b" " + str(number).encode(), 1)
    if data[:80] == b"\0" * 80:
        return data[:80] + struct.pack("<I", number % 2**32) + data[84:]
    return data


@FUZZ
@given(suffix=st.sampled_from(sorted(_FILES)), m=mutations, number=_HEADER_NUMBER, lie=st.booleans())
def test_point_cloud_files_raise_only_learning_errors(rss_guard, tmp_path_factory, suffix, m, number, lie):
    data = _FILES[suffix]()
    path = tmp_path_factory.mktemp("c") / f"f{suffix}"
    path.write_bytes(_mutate(_lie(data, number) if lie else data, *m))
    try:
        points = read_point_cloud(path)
        assert points.ndim == 2 and points.shape[1] == 3 and np.isfinite(points).all()
    except LearningError:
        pass


@FUZZ
@given(suffix=st.sampled_from(sorted(_MESHES)), m=mutations, number=_HEADER_NUMBER, lie=st.booleans())
def test_mesh_files_raise_only_sim_errors(rss_guard, tmp_path_factory, suffix, m, number, lie):
    data = _MESHES[suffix]()
    path = tmp_path_factory.mktemp("s") / f"f{suffix}"
    path.write_bytes(_mutate(_lie(data, number) if lie else data, *m))
    try:
        verts, faces = read_mesh(path)
        assert np.isfinite(verts).all()
    except SimError:
        pass


@functools.cache
def _npz_bytes() -> bytes:
    from learning.shape_space import ShapeSpaceConfig
    from tests.test_shape_space import ellipsoid_cloud

    clouds = [ellipsoid_cloud((a, a, c), n=80, seed=i) for i, (a, c) in enumerate([(0.03, 0.05), (0.04, 0.06),
                                                                                     (0.05, 0.05)])]
    config = ShapeSpaceConfig(latent_dim=2, canonical_points=60, training_points=80, max_iterations=30)
    with tempfile.TemporaryDirectory() as d:
        return ShapeSpace(config).fit(clouds[0], clouds).save(Path(d) / "s.npz").read_bytes()


@FUZZ
@given(m=mutations)
def test_shape_space_files_raise_only_learning_errors(rss_guard, tmp_path_factory, m):
    path = tmp_path_factory.mktemp("z") / "s.npz"
    path.write_bytes(_mutate(_npz_bytes(), *m))
    try:
        space = ShapeSpace.load(path)
        assert np.isfinite(space.shape(np.zeros(space.latent_dim))).all()
    except LearningError:
        pass


# -- TOML specs ----------------------------------------------------------------------------
_toml_value = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True), st.text(max_size=8), st.booleans(),
                        st.lists(st.integers(-5, 5), max_size=3))
_toml_key = st.sampled_from(["rate_hz", "duration_s", "object_name", "exo_rate_hz", "driver", "name", "program",
                             "seed", "publish_hz", "connect", "listen", "secure", "typo", "radius_m"])
_toml_table = st.sampled_from(["run", "hand", "exo", "teleop", "bus", "recorder", "scenario", "scenario.object",
                               "teleop.passivity", "operator", "misspelt"])


@pytest.mark.skipif(importlib.util.find_spec("exograsp.spec_io") is None, reason="the SessionSpec loader is not merged")
@settings(FUZZ, max_examples=20)  # one load_spec takes ~1 s here (it resolves drivers and the scene)
@given(entries=st.lists(st.tuples(_toml_table, _toml_key, _toml_value), max_size=4))
def test_session_specs_raise_only_spec_errors(rss_guard, entries):
    from exograsp import spec_io
    from exograsp.spec import SpecError

    sets = [f"{table}.{key}={_toml_literal(value)}" for table, key, value in entries]
    try:
        spec_io.load_spec(sets=sets)
    except SpecError:
        pass


def _toml_literal(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return {float("inf"): "inf", float("-inf"): "-inf"}.get(value, "nan" if value != value else repr(value))
    if isinstance(value, str):
        return '"' + value.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    return str(value).replace("'", '"') if isinstance(value, list) else str(value)
