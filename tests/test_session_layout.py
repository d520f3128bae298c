"""Where the teleop node runs in a real-time session (``process.teleop_in``): at the exo's
1 kHz in the exo node's process, stepped right after the exo in its loop."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from exograsp.node_cli import _node_rate
from exograsp.paths import calibration_path
from exograsp.session import RealtimeSession, teleop_in_exo
from exograsp.sim_scenario import virtual_calibration
from exograsp.spec import SpecError
from exograsp.spec_io import load_spec
from exograsp.operator_calibration import save_calibration
from recordings.recorder import new_session_id
from teleop.bus import topics
from teleop.rate import RateStats


def test_teleop_in_names_a_known_host_and_auto_follows_the_rates():
    assert load_spec().process.teleop_in == "auto"
    assert not teleop_in_exo(load_spec(values={"teleop.rate_hz": 100.0}))  # a slower law: its own process
    assert teleop_in_exo(load_spec(values={"teleop.rate_hz": 1000.0}))  # at the exo's 1 kHz: in its loop
    assert teleop_in_exo(load_spec(values={"teleop.rate_hz": 100.0, "process.teleop_in": "exo"}))
    assert not teleop_in_exo(load_spec(values={"teleop.rate_hz": 1000.0, "process.teleop_in": "own"}))
    with pytest.raises(SpecError, match="teleop_in"):
        load_spec(values={"process.teleop_in": "hand"})


@pytest.mark.slow
def test_the_teleop_node_runs_in_the_exo_loop_and_handles_each_sample_in_its_cycle(tmp_path):
    from recordings.reader import Recording  # (heavy: mcap)

    spec = load_spec(values={"operator.calibration_dir": str(tmp_path / "calibration"), "session.duration_s": 4.0,
                             "scenario.object.name": "glass", "teleop.rate_hz": 1000.0})
    save_calibration(calibration_path(spec), *virtual_calibration(spec))
    session = RealtimeSession(spec, out_dir=tmp_path, session_id=new_session_id(), status_stream=io.StringIO())
    result = session.run()
    assert not result.died, result.died
    assert "teleop" not in session.children and {"exo", "hand", "recorder"} <= set(session.children)
    exo, teleop = result.summaries["exo"], result.summaries["teleop"]
    assert exo["process"] == teleop["process"] == "exo+teleop"
    assert teleop["rate"]["cycles"] == exo["rate"]["cycles"] > 1000  # one loop steps both
    # a hand command every cycle once both streams are fresh (the hand's first state may come a
    # few cycles after the shared loop starts)
    assert teleop["rate"]["cycles"] - 50 <= teleop["counters"]["published"] <= teleop["rate"]["cycles"]
    with Recording(result.recording) as rec:
        samples = [x for _, m in rec.messages([topics.STATUS]) for x in json.loads(m.data)["latency_samples_ms"]]
        exo_samples = rec.message_counts[topics.EXO_JOINT_STATES]
        assert rec.message_counts[topics.HAND_COMMANDS] > 0.9 * teleop["rate"]["cycles"]
    # every exo sample is mapped in the cycle that published it: no sample skipped, well below a period
    assert len(samples) > 0.9 * exo_samples
    assert np.median(samples) < 1.0


class _Slow:
    """A node stepped every 10th cycle of a 1 kHz loop."""

    period_s = 0.01

    def counters(self):
        return {"cycles": 42, "overruns": 3}


def test_a_node_slower_than_its_loop_reports_its_own_cycles_and_overruns():
    stats = RateStats(1000.0, 420, 7, 1e-3, 1e-5, 2e-3)
    slow = _node_rate(_Slow(), stats)
    assert slow["rate_hz"] == 100.0 and slow["cycles"] == 42 and slow["overruns"] == 3
    assert slow["loop_rate_hz"] == 1000.0 and slow["max_period_s"] == 2e-3

    class Fast(_Slow):
        period_s = 1e-3

    assert _node_rate(Fast(), stats) == stats.as_dict()  # stepped every cycle: the loop's own figures
