"""``exograsp bench``: discovery by convention, references across benchmarks, the quick table."""

import json

import pytest

from exograsp.bench import Row, discover, format_table, resolve_references, run_all


def test_discovery_follows_the_convention(tmp_path):
    (tmp_path / "a_bench.py").write_text("def bench(quick):\n    return []\n")
    (tmp_path / "helper.py").write_text("def other():\n    pass\n")
    (tmp_path / "_private.py").write_text("def bench(quick):\n    return []\n")
    assert [p.name for p in discover(folder=tmp_path)] == ["a_bench.py"]
    shipped = {p.stem for p in discover()}
    assert {"cpd_vs_pycpd", "session_realtime", "bus_latency", "sparse_scans", "shape_inference"} <= shipped


def test_references_resolve_across_benchmarks_and_ratios():
    rows = [Row("latency p50", 2.0, "ms", ref_key="bus:raw p50", bench="session"),
            Row("raw p50", 0.5, "ms", bench="bus"), Row("no ref", 1.0, bench="x"),
            Row("dangling", 1.0, ref_key="nope:nothing", bench="x")]
    resolve_references(rows)
    assert rows[0].ref_value == 0.5 and rows[0].ratio == pytest.approx(4.0) and "bus" in rows[0].ref_label
    assert rows[2].ratio is None and rows[3].ratio is None
    table = format_table(rows)
    assert "| session | latency p50 | 2 ms | bus: raw p50 | 0.5 ms | 4 |" in table


def test_a_failing_benchmark_is_reported_not_fatal(tmp_path):
    (tmp_path / "ok.py").write_text("from exograsp.bench import Row\n\ndef bench(quick):\n"
                                    "    print('chatter')\n    return [Row('x', 2.0, 's', 'ref', 4.0)]\n")
    (tmp_path / "bad.py").write_text("def bench(quick):\n    raise RuntimeError('broken on purpose')\n")
    rows, failures = run_all(discover(folder=tmp_path), quick=True, timeout_s=120)
    assert [r.figure for r in rows if r.bench == "ok"][:1] == ["x"] and rows[0].ratio == 0.5
    assert any(r.figure.startswith("peak memory") and r.value > 10 for r in rows)  # MB of a Python process
    assert len(failures) == 1 and "bad" in failures[0] and "broken on purpose" in failures[0]


@pytest.mark.slow
def test_bench_quick_prints_one_table_of_every_benchmark(tmp_path, capsys):
    from exograsp.cli import main

    out = tmp_path / "bench.json"
    rc = main(["bench", "--quick", "--json", str(out)])
    data = json.loads(out.read_text())
    assert rc == 0, data["failures"]
    benches = {r["bench"] for r in data["rows"]}
    assert {p.stem for p in discover()} <= benches
    cpd = {r["figure"]: r for r in data["rows"] if r["bench"] == "cpd_vs_pycpd"}
    speed = next(r for f, r in cpd.items() if f.endswith(": time"))
    assert speed["ref_value"] > 0 and speed["ratio"] < 1.0  # faster than pycpd, measured in the same run
    lat = [r for r in data["rows"] if r["bench"] == "session_realtime" and "latency p50" in r["figure"]]
    assert lat and all(r["ref_value"] is not None for r in lat)  # beside the raw Zenoh latency
    assert "| benchmark | figure | value |" in capsys.readouterr().out
