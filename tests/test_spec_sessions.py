"""The spec end to end (the acceptance tests of one spec, one builder): real-time children
build exactly what lockstep builds, a --set gain reaches the law in both modes and is in
the recording, and no event of a real-time session is lost at start-up."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading

import numpy as np
import pytest

from exograsp.build import build_nodes
from exograsp.cli import main
from exograsp.operator_calibration import save_calibration
from exograsp.paths import calibration_path
from exograsp.session import RealtimeSession
from exograsp.sim_scenario import virtual_calibration
from exograsp.spec_io import load_spec
from hardware.clock import SimClock
from recordings.mcap_writer import GAPS_METADATA
from recordings.reader import Recording
from recordings.recorder import new_session_id
from teleop.bus import BusConfig, LocalBus, ZenohBus, codec, topics

from tests.spec_fixtures import every_field_changed

pytestmark = pytest.mark.slow
THUMB_GAIN_ZERO = "teleop.force_reflection.gain=[0.0, 0.3, 0.3, 0.3, 0.3]"


def _calibrate(spec):
    save_calibration(calibration_path(spec), *virtual_calibration(spec))
    return spec


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("calibration")
    _calibrate(load_spec(values={"operator.calibration_dir": str(d)}))
    return d


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def test_realtime_children_build_exactly_what_lockstep_builds(tmp_path):
    spec = _calibrate(every_field_changed(str(tmp_path / "calibration")))
    result = RealtimeSession(spec, out_dir=tmp_path, session_id=new_session_id()).run()
    assert not result.died, result.died
    effective = load_spec(result.spec_path)
    built = build_nodes(effective, LocalBus(), SimClock())
    try:
        lockstep = json.loads(json.dumps(built.configs(), default=float))
    finally:
        built.close()
    for name in ("hand", "exo", "teleop"):
        child = result.ready[name]["configs"]
        assert child.keys() == lockstep[name].keys()
        for part in child:  # field by field, so that a failure names the config
            assert child[part] == lockstep[name][part], (name, part)
    assert lockstep["teleop"]["node"]["rate_hz"] == 50.0 and lockstep["exo"]["passivity"]["credit_limit_j"] == 0.005 * 1.25


def _feedback(recording):
    with Recording(recording) as rec:
        fb = rec.joint_states(topics.FEEDBACK)
        spec_toml = rec.metadata_values("exograsp.spec")["toml"]
    return fb.effort, spec_toml


@pytest.mark.parametrize("mode", [["--lockstep"], []], ids=["lockstep", "realtime"])
def test_a_set_thumb_gain_of_zero_zeroes_the_thumbs_feedback_in_both_modes(tmp_path, calibration_dir, mode):
    proc = subprocess.run(
        [sys.executable, "-m", "exograsp", "session", "--sim", *mode, "--duration", "4", "--object", "glass",
         "--out", str(tmp_path), "--calibration-dir", str(calibration_dir), "--set", THUMB_GAIN_ZERO, "--json"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    recording = next(tmp_path.glob("*.mcap"))
    effort, spec_toml = _feedback(recording)
    assert len(effort) > 100
    assert np.all(effort[:, :5] == 0.0)  # the 5 thumb joints: exactly zero
    assert np.abs(effort[:, 5:8]).max() > 1e-3  # the index (abduction, MCP, PIP) felt the glass
    recorded = load_spec(data=__import__("tomllib").loads(spec_toml))
    assert recorded.teleop.force_reflection.gain == (0.0, 0.3, 0.3, 0.3, 0.3)
    assert load_spec(recording.with_suffix("").with_suffix(".spec.toml")) == recorded  # the file beside it
    with Recording(recording) as rec:
        obj = rec.metadata_values("object")
    assert obj["name"] == "glass" and obj["height_m"] == 0.12  # the replay and the export draw it


def test_a_session_runs_again_from_its_spec_file(tmp_path, calibration_dir):
    first = tmp_path / "first"
    assert main(["session", "--lockstep", "--duration", "3.5", "--seed", "5", "--object", "glass",
                 "--out", str(first), "--calibration-dir", str(calibration_dir), "--json"]) == 0
    spec_file = next(first.glob("*.spec.toml"))
    again = tmp_path / "again"
    assert main(["session", "--lockstep", "--config", str(spec_file), "--out", str(again), "--json"]) == 0
    assert load_spec(next(again.glob("*.spec.toml"))) == load_spec(spec_file)
    with Recording(next(first.glob("*.mcap"))) as a, Recording(next(again.glob("*.mcap"))) as b:
        np.testing.assert_array_equal(a.joint_states(topics.EXO_JOINT_STATES).position,
                                      b.joint_states(topics.EXO_JOINT_STATES).position)  # the same session
        import rerun as rr

        from recordings.view import object_shape as _object_shape

        shape = _object_shape(rr, a.metadata_values("object"))  # the replay draws the recorded glass
        assert isinstance(shape, rr.Cylinders3D)
    # the export's object_params carry the object's parameters
    import pyarrow.parquet as pq

    from recordings.export import ExportFilter, export

    rows = pq.read_table(export([first], tmp_path / "demo", ExportFilter(), progress=False)).to_pylist()
    assert rows and all(json.loads(r["object_params"])["height_m"] == 0.12 for r in rows)


class _Subscriber:
    """An independent Zenoh peer that keeps every EVENTS message it sees."""

    def __init__(self, endpoint: str) -> None:
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self.bus = ZenohBus(BusConfig(listen=(endpoint,)))
        self.bus.subscribe(topics.EVENTS, self._on_event)

    def _on_event(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.events.append(codec.json_from_payload(payload))

    def close(self) -> None:
        self.bus.close()


def test_no_event_of_a_realtime_session_is_lost_at_start_up(tmp_path, calibration_dir, capsys):
    for i in range(5):
        endpoint = _free_endpoint()
        subscriber = _Subscriber(endpoint)
        try:
            spec = load_spec(values={"operator.calibration_dir": str(calibration_dir), "session.duration_s": 3.0,
                                     "session.seed": i, "scenario.object.name": "sphere", "bus.connect": [endpoint]})
            result = RealtimeSession(spec, out_dir=tmp_path / str(i), session_id=new_session_id()).run()
        finally:
            subscriber.close()
        seen = subscriber.events
        starts = [e for e in seen if e.get("kind") == "episode_start"]
        assert starts, seen  # the operator began an episode within the session
        with Recording(result.recording) as rec:
            recorded = {json.dumps({k: v for k, v in e.items() if k != "log_time_ns"}, sort_keys=True)
                        for e in rec.events()}
            episodes = rec.episodes()
            # no stream fell silent while the session ran (the nodes' start-up under SCHED_FIFO
            # starved the recorder for ~0.13 s, twice): only the silences after the nodes stop
            inside = {k: [w for w in v if w[1] <= rec.end_ns] for k, v in rec.metadata_values(GAPS_METADATA).items()}
        assert not any(inside.values()), (i, inside)
        missing = [e for e in seen if json.dumps(e, sort_keys=True) not in recorded]
        assert not missing, (i, missing)
        assert len(episodes) == len(starts) and [ep.label for ep in episodes] == [e["label"] for e in starts]
        assert all(ep.label for ep in episodes)  # the operator's label (its Feix grasp)
        assert main(["recordings", "info", str(result.recording)]) == 0
        out = capsys.readouterr()
        assert "outside an episode" not in out.out + out.err
        assert f"episodes: {len(starts)}" in out.out
