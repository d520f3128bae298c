"""The teleop node's cycle at 1 kHz without the physics: µs per cycle, and a profile.

Replays a recorded input sequence (operator joints and hand channel states of a lockstep
glass grasp, ``tests/data/teleop_inputs.npz``; ``--capture`` records a new one) into a
``TeleopNode`` on a ``LocalBus`` (``exograsp.replay_inputs``), so the cost measured is the
node's own: decoding its inputs, the laws, encoding and publishing its outputs.

Timings on a loaded machine: run it as ``chrt -f 30 ...`` (SCHED_FIFO, root) so other work
does not share its core. Usage::

    .venv/bin/python benchmarks/teleop_cycle.py                  # µs per cycle, 5 s of inputs
    .venv/bin/python benchmarks/teleop_cycle.py --profile 25     # + the top 25 of cProfile
    .venv/bin/python benchmarks/teleop_cycle.py --capture FILE --start 3 --seconds 1.5
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_INPUTS = ROOT / "tests" / "data" / "teleop_inputs.npz"


def capture(path: Path, seconds: float, start_s: float = 0.0) -> None:
    """Record the two input streams of a lockstep glass session (teleop at 1 kHz) from
    ``start_s`` for ``seconds`` (times shifted to start at 0)."""
    from exograsp.lockstep import LockstepSession
    from exograsp.spec_io import load_spec
    from teleop.bus import codec, topics
    from teleop.calibration import Calibration

    spec = load_spec(values={"teleop.rate_hz": 1000.0, "recorder.enabled": False})
    streams: dict = {topics.EXO_JOINT_STATES: [], topics.HAND_CHANNEL_STATES: []}
    with LockstepSession(spec, calibration=Calibration.nominal(), trace=False) as s:
        def keep(key, payload):
            streams[key].append((s.clock.now_s(), codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, payload))))

        for key in streams:
            s.bus.subscribe(key, keep)
        s.run(start_s + seconds)
    exo, hand = ([(max(t - start_s, 0.0), m) for t, m in streams[k] if t >= start_s - 1e-9]
                 for k in (topics.EXO_JOINT_STATES, topics.HAND_CHANNEL_STATES))
    # (velocities are not kept: the teleop node does not read them)
    np.savez_compressed(path, exo_t_s=[t for t, _ in exo], exo_q_rad=[m.position for _, m in exo],
                        hand_t_s=[t for t, _ in hand], hand_q_rad=[m.position for _, m in hand],
                        hand_i_a=[m.effort for _, m in hand])
    print(f"captured {len(exo)} exo and {len(hand)} hand messages over {seconds} s into {path}")


def make_teleop(rate_hz: float = 1000.0, **config):
    from hardware.uhex_kinematics import UHexKinematics
    from teleop.calibration import Calibration
    from teleop.teleop_node import TeleopLaws, TeleopNode, TeleopNodeConfig

    kin = UHexKinematics()

    def make(bus, clock):
        return TeleopNode(bus, clock, TeleopNodeConfig(rate_hz=rate_hz, **config),
                          laws=TeleopLaws.default(Calibration.nominal()), kinematics=kin)

    return make


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=Path, default=DEFAULT_INPUTS)
    ap.add_argument("--capture", type=Path, default=None, metavar="FILE", help="record a new input sequence")
    ap.add_argument("--seconds", type=float, default=1.5, help="length of a capture [s]")
    ap.add_argument("--start", type=float, default=3.0, help="start of a capture in the session [s]")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="print the top N functions by cumulative time")
    args = ap.parse_args(argv)
    if args.capture is not None:
        capture(args.capture, args.seconds, args.start)
        return 0
    from exograsp.replay_inputs import replay

    inputs = dict(np.load(args.inputs))
    n = int(round(inputs["exo_t_s"][-1] * 1000.0))
    make = make_teleop()
    replay(make, inputs, min(n, 300), decode=False)  # warm-up (imports, caches)
    t0, c0 = time.perf_counter(), time.process_time()
    _, node = replay(make, inputs, n, decode=False)
    wall_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    compute_us = 1e6 * np.asarray(node._compute_s)
    print(f"teleop cycle at 1 kHz, {n} cycles: replay {1e6 * wall_s / n:.1f} µs wall, {1e6 * cpu_s / n:.1f} µs CPU per "
          f"cycle (incl. publishing the inputs); node step() p50 {np.percentile(compute_us, 50):.1f} µs, "
          f"p99 {np.percentile(compute_us, 99):.1f} µs (last {compute_us.size} cycles); after the 1 s feedback "
          f"fade-in (last {n - 1000} cycles): mean {compute_us[-(n - 1000):].mean():.1f} µs, "
          f"p50 {np.percentile(compute_us[-(n - 1000):], 50):.1f} µs")
    if args.profile:
        prof = cProfile.Profile()
        replay(make, inputs, n, decode=False, before_cycle=lambda k, _: prof.enable() if k == 0 else None)
        prof.disable()
        out = io.StringIO()
        st = pstats.Stats(prof, stream=out)
        st.sort_stats("tottime").print_stats(args.profile)
        print(f"(per cycle: divide by {n})")
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
