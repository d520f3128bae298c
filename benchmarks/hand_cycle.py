"""The hand node's 1 kHz cycle (sim SVH): CPU time per cycle, publish cycles apart, and a profile.

The spec's hand node (``exograsp.build``, default spec: MuJoCo SVH holding the scenario's
object) on a ``LocalBus`` in lockstep, with a valid hand command put before every cycle (the
10x load's 1 kHz command stream) and one malformed one every ``--bad-every`` cycles (rejected
and counted). ``time.thread_time`` of each ``step()`` is kept; publish cycles (every
``rate_hz / publish_hz``-th: states and poses encoded and put) are reported apart, since a
1 kHz loop overruns when one cycle's work passes 1 ms. The physics is in the figure: it is
most of the cycle.

Usage: ``PYTHONPATH=$PWD .venv/bin/python benchmarks/hand_cycle.py [--seconds 5] [--profile 25]``
(on a loaded machine: ``chrt -f 30 ...``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import time

import numpy as np

from exograsp.build import build_nodes
from exograsp.spec_io import load_spec
from hardware import svh
from hardware.clock import SimClock
from teleop.bus import LocalBus, codec, topics


def run(seconds: float, bad_every: int = 100, profile: int = 0) -> dict:
    clock = SimClock()
    with LocalBus() as bus:
        built = build_nodes(load_spec(None), bus, clock, only=("hand",))
        node = built.nodes["hand"]
        pub = bus.publisher(topics.HAND_COMMANDS)
        enc = codec.JointStateEncoder(svh.CHANNEL_FULL_NAMES, ("position",))
        n = int(round(seconds / node.period_s))
        every = node._publish_every
        cpu = np.empty(n)
        prof = cProfile.Profile() if profile else None
        try:
            for k in range(n):
                t_s = clock.now_s()
                pub.put(b"\x00\x01\x00\x00garbage" if bad_every and k % bad_every == 0 else
                        enc.encode(t_s, 0.3 + 0.2 * np.sin(2 * np.pi * 0.5 * t_s + np.arange(9) * 0.1)))
                if prof is not None:
                    prof.enable()
                c0 = time.thread_time()
                node.step()
                cpu[k] = time.thread_time() - c0
                if prof is not None:
                    prof.disable()
                clock.advance_s(node.period_s)
            counters = node.counters()
        finally:
            built.close()
    publish = np.arange(n) % every == 0
    out = {"cycles": n, "counters": counters}
    for name, sel in (("all", slice(None)), ("publish", publish), ("other", ~publish)):
        c = cpu[sel] * 1e3
        out[name] = {"mean_ms": float(c.mean()), "p50_ms": float(np.median(c)), "p99_ms": float(np.percentile(c, 99)),
                     "over_1ms": float(np.mean(c > 1.0))}
    if prof is not None:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(profile)
        out["profile"] = s.getvalue()
    return out


def bench(quick: bool):
    """Rows for ``exograsp bench``: CPU per hand cycle (publish cycles apart) against 1 ms."""
    from exograsp.bench import Row

    r = run(0.2 if quick else 5.0)
    return [Row("hand node cycle CPU mean (sim, commands at 1 kHz)", r["all"]["mean_ms"], "ms", "period", 1.0),
            Row("hand node publish-cycle CPU p99", r["publish"]["p99_ms"], "ms", "period", 1.0)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--bad-every", type=int, default=100)
    p.add_argument("--profile", type=int, default=0, metavar="N", help="print the top N functions of cProfile")
    args = p.parse_args()
    r = run(args.seconds, args.bad_every, args.profile)
    for name in ("all", "publish", "other"):
        x = r[name]
        print(f"{name:8s}: CPU mean {x['mean_ms']:.3f} ms, p50 {x['p50_ms']:.3f}, p99 {x['p99_ms']:.3f}, "
              f"{100 * x['over_1ms']:.2f} % over 1 ms")
    c = r["counters"]
    print(f"{r['cycles']} cycles; commands received {c['commands_received']}, rejected {c['commands_rejected']}, "
          f"applied {c['commands_applied']}; load {os.getloadavg()[0]:.2f}")
    if "profile" in r:
        print(r["profile"])


if __name__ == "__main__":
    main()
