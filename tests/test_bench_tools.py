"""tools/compare_results.py (the README's comparison table and CSV from bench_ops.py JSON)
and tools/merge_results.py (several runs' JSON merged into one)."""

import csv
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("compare_results", ROOT / "tools" / "compare_results.py")
compare_results = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_results)
spec = importlib.util.spec_from_file_location("merge_results", ROOT / "tools" / "merge_results.py")
merge_results = importlib.util.module_from_spec(spec)
spec.loader.exec_module(merge_results)


def row(time_ms, impl="fused", op="gwc_volume", pct=50.0):
    return {"shape": "s B1", "op": op, "dtype": "float32", "impl": impl, "pass": "fwd",
            "time_ms": time_ms, "pct_of_floor": pct}


def write(path, rows, meta=None):
    path.write_text(json.dumps({"meta": meta or {}, "rows": rows}))
    return path


def test_table_against_base(tmp_path, capsys):
    new = write(tmp_path / "new.json", [row(0.1, pct=62.4), row(1.0, impl="reference"), row(0.2, op="soft_argmin")])
    base = write(tmp_path / "base.json", [row(0.15, pct=41.6)])
    assert compare_results.main([str(new), "--base", str(base), "--csv", str(tmp_path / "new.csv")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "| shape | op | dtype | pass | base | new | speedup |"
    assert lines[2] == "| s B1 | gwc_volume | float32 | fwd | 150 (42%) | 100 (62%) | 1.50 |"
    assert lines[3] == "| s B1 | soft_argmin | float32 | fwd | - | 200 (50%) | - |"
    assert len(lines) == 4  # the reference row is not a fused one
    with open(tmp_path / "new.csv") as f:
        assert [r["impl"] for r in csv.DictReader(f)] == ["fused", "reference", "fused"]


def test_table_alone(tmp_path, capsys):
    new = write(tmp_path / "new.json", [row(0.1)])
    compare_results.main([str(new)])
    assert capsys.readouterr().out.splitlines()[2] == "| s B1 | gwc_volume | float32 | fwd | 100 (50%) |"


def test_merge_runs(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = write(tmp_path / "a" / "ops_gpu.json", [row(0.1)], {"device": "GPU", "copy_bandwidth_GBps": 4000.0})
    b = write(tmp_path / "b" / "ops_gpu.json", [row(0.2, op="soft_argmin")],
              {"device": "GPU", "copy_bandwidth_GBps": 4100.0})
    assert merge_results.main([str(tmp_path / "out"), str(a), str(b)]) == 0
    merged = json.loads((tmp_path / "out" / "ops_gpu.json").read_text())
    assert [r["op"] for r in merged["rows"]] == ["gwc_volume", "soft_argmin"]
    assert merged["meta"]["copy_bandwidth_GBps_runs"] == [4000.0, 4100.0]


def test_merge_refuses_two_devices(tmp_path):
    a = write(tmp_path / "a.json", [row(0.1)], {"device": "H100", "copy_bandwidth_GBps": 3000.0})
    b = write(tmp_path / "b.json", [row(0.1)], {"device": "H200", "copy_bandwidth_GBps": 4000.0})
    with pytest.raises(SystemExit, match="several devices"):
        merge_results.main([str(tmp_path / "out"), str(a), str(b)])
