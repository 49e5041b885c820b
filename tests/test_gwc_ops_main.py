"""``python -m gwc_ops``: the build information, a check of every op against the reference
(exit status 1 when one disagrees) and the speed table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gwc_ops
from gwc_ops import __main__ as gwc_ops_main

ROOT = Path(__file__).resolve().parents[1]
OPS = ("gwc_volume", "concat_volume", "cost_volume", "soft_argmin", "upsample_soft_argmin")


def _check_lines(stdout: str) -> dict[str, str]:
    """{op: its line} of the checks' table."""
    lines = {}
    for line in stdout.splitlines():
        fields = line.split()
        if fields and fields[0] in OPS and "forward+backward" in line:
            lines[fields[0]] = line
    return lines


def test_module_prints_the_build_and_passes_every_op_check():
    result = subprocess.run([sys.executable, "-m", "gwc_ops", "--device", "cpu", "--no-speed"],
                            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    lines = result.stdout.splitlines()
    assert lines[0] == "gwc_ops build:"
    # What this process's build says, but the thread count (the child's own).
    printed, here = json.loads(lines[1]), json.loads(json.dumps(gwc_ops.build_info()))
    assert printed.keys() == here.keys()
    assert {k: v for k, v in printed.items() if k != "num_threads"} == {
        k: v for k, v in here.items() if k != "num_threads"}
    assert "checks on cpu:" in lines
    checks = _check_lines(result.stdout)
    assert sorted(checks) == sorted(OPS)
    for op, line in checks.items():
        assert line.endswith(" ok"), line
        # float64 on both sides: the fused kernels agree with the reference to rounding.
        assert float(line.split("=")[1].split()[0]) < 1e-10, line
    assert "speed-up" not in result.stdout  # --no-speed


def test_a_wrong_op_fails_its_check_and_the_exit_status(monkeypatch, capsys):
    real = gwc_ops.soft_argmin
    monkeypatch.setattr(gwc_ops, "soft_argmin", lambda cost: real(cost) * (1 + 1e-8))
    assert gwc_ops_main.main(["--device", "cpu", "--no-speed"]) == 1
    checks = _check_lines(capsys.readouterr().out)
    assert checks["soft_argmin"].endswith("FAILED"), checks["soft_argmin"]
    assert all(line.endswith(" ok") for op, line in checks.items() if op != "soft_argmin")


def test_speed_table_has_a_row_per_op_with_reference_over_fused_time(monkeypatch, capsys):
    # Fixed times instead of the real workloads (seconds on the CPU): fused 2 ms, reference
    # 6 ms, told apart by the reference module the lambda calls.
    def fake_time(fn, device, reps):
        return 6e-3 if "reference" in fn.__code__.co_names else 2e-3

    monkeypatch.setattr(gwc_ops_main, "_time", fake_time)
    assert gwc_ops_main.main(["--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "forward on cpu" in out
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines()
            if line.split() and line.split()[0] in OPS and "forward+backward" not in line}
    assert sorted(rows) == sorted(OPS)
    assert all(row == ["2.00", "6.00", "3.0x"] for row in rows.values()), rows
