"""``exograsp bench [--quick] [--json FILE] [NAME ...]``: every benchmark in ``benchmarks/``, one table.

A benchmark is a file ``benchmarks/NAME.py`` that defines ``bench(quick: bool) -> list[Row]``
(see ``benchmarks/README.md``). Each runs in its own process (``python -m exograsp.bench --child
FILE``), so its peak resident memory is its own; the rows come back as JSON on stdout. A row holds
one figure and, beside it, the reference it should be read against, measured in the same run
(``ref_value``), another benchmark's figure (``ref_key = "NAME:figure"``) or a fixed target
(``ref_value`` with ``ref_label`` "paper" / "target"); the table prints the ratio value / reference.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import re
import resource
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent.parent / "benchmarks"


@dataclass
class Row:
    """One figure of a benchmark. ``ref_key`` ("bench:figure") takes its reference from another row."""

    figure: str
    value: float
    unit: str = ""
    ref_label: str = ""
    ref_value: float | None = None
    ref_key: str = ""
    note: str = ""
    bench: str = field(default="")

    @property
    def ratio(self) -> float | None:
        if self.ref_value is None or not self.ref_value or not math.isfinite(self.ref_value):
            return None
        return self.value / self.ref_value


def discover(names: list[str] | None = None, folder: Path = BENCH_DIR) -> list[Path]:
    """Benchmark files (defining ``bench(``) in ``folder``, by name; ``names``: substrings to keep."""
    files = sorted(p for p in folder.glob("*.py") if not p.name.startswith("_")
                   and re.search(r"^def bench\(", p.read_text(encoding="utf-8"), re.MULTILINE))
    return [p for p in files if not names or any(n in p.stem for n in names)]


def run_child(path: Path, quick: bool) -> list[dict]:
    """Import one benchmark file, run ``bench(quick)``, add its peak memory; the rows as dicts."""
    sys.path.insert(0, str(path.parent.parent))
    spec = importlib.util.spec_from_file_location(f"benchmarks.{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the rows
        rows = list(module.bench(quick))
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rows += [Row("peak memory (whole benchmark process)", peak_mb, "MB"), Row("wall time", wall, "s")]
    return [asdict(r) for r in rows]


def run_all(files: list[Path], quick: bool, timeout_s: float = 1800.0, echo=None, after_each=None
            ) -> tuple[list[Row], list[str]]:
    """Run every file in its own process; (rows with references resolved, failures).
    ``after_each(rows, failures)`` is called after each benchmark (e.g. to save partial results)."""
    rows, failures = [], []
    for path in files:
        if after_each and (rows or failures):
            after_each(rows, failures)
        if echo:
            echo(f"running {path.stem} ...")
        cmd = [sys.executable, "-m", "exograsp.bench", "--child", str(path)] + (["--quick"] if quick else [])
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=os.environ.copy())
        except subprocess.TimeoutExpired:
            failures.append(f"{path.stem}: timed out after {timeout_s:.0f} s")
            continue
        if echo:
            echo(f"  {path.stem}: {time.perf_counter() - t0:.1f} s")
        line = next((ln for ln in reversed(proc.stdout.splitlines()) if ln.startswith("[")), None)
        if proc.returncode != 0 or line is None:
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            failures.append(f"{path.stem}: exit {proc.returncode}: {tail}")
            continue
        rows += [Row(**{**r, "bench": path.stem}) for r in json.loads(line)]
    resolve_references(rows)
    return rows, failures


def resolve_references(rows: list[Row]) -> None:
    """Fill ``ref_value`` of rows whose ``ref_key`` names another row; unknown keys stay empty."""
    index = {f"{r.bench}:{r.figure}": r for r in rows}
    for r in rows:
        if r.ref_key and r.ref_key in index:
            other = index[r.ref_key]
            r.ref_value = other.value
            r.ref_label = r.ref_label or f"{other.bench}: {other.figure}"


def format_table(rows: list[Row]) -> str:
    """A Markdown table: benchmark, figure, value, reference, reference value, ratio."""
    out = ["| benchmark | figure | value | reference | ref. value | ratio |", "|---|---|---:|---|---:|---:|"]
    for r in rows:
        ratio = r.ratio
        ref = "" if r.ref_value is None else _num(r.ref_value, r.unit)
        out.append(f"| {r.bench} | {r.figure} | {_num(r.value, r.unit)} | {r.ref_label} | {ref} | "
                   f"{'' if ratio is None else f'{ratio:.3g}'} |")
    return "\n".join(out)


def _num(value: float, unit: str) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    text = f"{value:.3g}" if abs(value) < 1e4 else f"{value:,.0f}"
    return f"{text} {unit}".strip()


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run every benchmark in benchmarks/ and print one table",
                              description="Run every benchmark (benchmarks/*.py defining bench(quick)), each in "
                                          "its own process, and print one table: each figure beside its reference "
                                          "measured in the same run, and the ratio.")
    p.add_argument("names", nargs="*", metavar="NAME", help="only benchmarks whose file name contains NAME")
    p.add_argument("--quick", action="store_true", help="small sizes: seconds in all (what the test suite runs)")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON (updated after each benchmark)")
    p.add_argument("--list", action="store_true", help="list the benchmarks found and exit")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    files = discover(args.names)
    if args.list or not files:
        print("\n".join(p.stem for p in files) or f"no benchmarks found in {BENCH_DIR}")
        return 0 if files else 1
    load = os.getloadavg()[0]

    def save(rows, failures) -> None:
        if args.json:
            Path(args.json).write_text(json.dumps({"quick": args.quick, "load_average": load, "failures": failures,
                                                   "rows": [{**asdict(r), "ratio": r.ratio} for r in rows]}, indent=1))

    rows, failures = run_all(files, args.quick, echo=lambda s: print(s, file=sys.stderr, flush=True), after_each=save)
    print(f"exograsp bench{' --quick' if args.quick else ''}: {len(files)} benchmarks, load average {load:.1f} "
          f"on {os.cpu_count()} cores at the start (ratios are from the same run)\n")
    print(format_table(rows))
    for f in failures:
        print(f"FAILED {f}", file=sys.stderr)
    save(rows, failures)
    return 1 if failures else 0


def _child_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m exograsp.bench", description="run one benchmark file (internal)")
    ap.add_argument("--child", required=True, type=Path)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    rows = run_child(args.child, args.quick)
    sys.stdout.flush()
    print("\n" + json.dumps(rows), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
