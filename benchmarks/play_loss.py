"""Messages lost by ``recordings play`` over Zenoh into ``exograsp record``: lossless
publishers (the default) against the topics' own QoS (``--topic-qos``).

Usage: ``PYTHONPATH=$PWD .venv/bin/python benchmarks/play_loss.py FILE.mcap [--runs 1]``

``exograsp record`` listens on a free loopback port; ``exograsp recordings play FILE
--connect`` plays the file into it at its recorded rate; the recorder is stopped (SIGINT) and
the messages it wrote are counted per topic against the file's. The load average is printed:
the loss of the drop QoS depends on how busy the machine is.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from recordings.reader import Recording


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def once(path: Path, out: Path, topic_qos: bool) -> dict[str, tuple[int, int]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    exo = [sys.executable, "-m", "exograsp"]
    rec = subprocess.Popen([*exo, "record", "--out", str(out), "--listen", endpoint, "--session-id", "played"],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    if "recording to" not in rec.stdout.readline():
        rec.kill()
        raise SystemExit("exograsp record did not start")
    play = subprocess.run([*exo, "recordings", "play", str(path), "--connect", endpoint,
                           *(["--topic-qos"] if topic_qos else [])], capture_output=True, text=True)
    time.sleep(2.0)
    rec.send_signal(signal.SIGINT)
    rec.wait(120)
    if play.returncode:
        raise SystemExit(play.stderr[-2000:])
    with Recording(path) as src, Recording(out / "played.mcap") as got:
        sent, heard = src.message_counts, got.message_counts
    (out / "played.mcap").unlink()
    return {t: (n, heard.get(t, 0)) for t, n in sent.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("file", type=Path)
    p.add_argument("--runs", type=int, default=1)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for topic_qos in (True, False):
                load = os.getloadavg()
                counts = once(args.file, Path(tmp), topic_qos)
                sent = sum(n for n, _ in counts.values())
                heard = sum(h for _, h in counts.values())
                worst = max(counts, key=lambda t: (counts[t][0] - counts[t][1]) / max(1, counts[t][0]))
                print(f"run {i} {'topic QoS' if topic_qos else 'lossless '}: {heard}/{sent} recorded, lost "
                      f"{100 * (1 - heard / sent):.1f} % (worst {worst}: {counts[worst][1]}/{counts[worst][0]}); "
                      f"load {load[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
