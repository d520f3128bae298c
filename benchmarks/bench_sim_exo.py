"""Timing of the U-HEx kinematics and of SimExo in lockstep (prints numbers).

    .venv/bin/python benchmarks/bench_sim_exo.py
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from hardware import ExoCommand, SimClock  # noqa: E402
from hardware.uhex_kinematics import HUMAN_LOWER_RAD, HUMAN_UPPER_RAD, UHexKinematics  # noqa: E402
from sim_backend.sim_exo import SimExo  # noqa: E402


def lockstep_rtf(sim_s: float) -> float:
    """Real-time factor of SimExo in lockstep: 1 kHz physics, 100 Hz read/write, a moving operator."""
    clock = SimClock()
    exo = SimExo(clock=clock, program="power_sphere")
    exo.connect()
    exo.home()
    period = 0.01
    t0 = time.perf_counter()
    for _ in range(int(sim_s / period)):
        s = exo.read()
        exo.write(ExoCommand(-2.0 * np.maximum(s.motor_position_rad - 0.5, 0.0)))
        exo.advance(period)
        clock.advance_s(period)
        exo.pop_events()
    return sim_s / (time.perf_counter() - t0)


def bench(quick: bool):
    """Rows for ``exograsp bench``: SimExo lockstep real-time factor against real time."""
    from exograsp.bench import Row

    return [Row("SimExo lockstep real-time factor (1 kHz physics, 100 Hz cycle)", lockstep_rtf(1.0 if quick else 10.0),
                "x", "real time", 1.0)]


def main() -> None:
    t0 = time.perf_counter()
    kin = UHexKinematics()
    print(f"UHexKinematics() build: {1e3 * (time.perf_counter() - t0):.1f} ms")
    rng = np.random.default_rng(0)
    qs = rng.uniform(HUMAN_LOWER_RAD, HUMAN_UPPER_RAD, (2000, 14))
    t0 = time.perf_counter()
    for q in qs:
        kin.joint_torques(q, np.ones(5))
    print(f"joint_torques, random q (cold starts): {1e6 * (time.perf_counter() - t0) / len(qs):.0f} us/call")
    path = np.linspace(qs[0], qs[1], 2000)
    t0 = time.perf_counter()
    for q in path:
        kin.joint_torques(q, np.ones(5))
    print(f"joint_torques, smooth path (warm starts): {1e6 * (time.perf_counter() - t0) / len(path):.0f} us/call")

    rtf = lockstep_rtf(10.0)
    print(f"SimExo lockstep, 1 kHz physics, 100 Hz read/write: {rtf:.1f}x real time "
          f"({1e3 / rtf:.0f} us per 1 ms physics step)")


if __name__ == "__main__":
    main()
