"""The prepared GPU script runs end to end (on the CPU, with --quick) and writes every row it names."""

import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.mark.slow  # about a minute on a fresh machine (MuJoCo Warp compiles its CPU kernels)
def test_gpu_check_quick_on_the_cpu_writes_every_row(tmp_path):
    sys.path.insert(0, str(BENCH))
    try:
        import gpu_check
    finally:
        sys.path.remove(str(BENCH))
    out = tmp_path / "gpu.json"
    gpu_check.main(["--device", "cpu", "--quick", "--out", str(out)])
    r = json.loads(out.read_text())
    assert r["device"] == "cpu" and r["quick"] is True
    assert [row["worlds"] for row in r["mpm"]] == [1, 2]
    for row in r["mpm"]:
        assert "error" not in row, row
        assert row["coupled_tick_ms_median"] > 0 and row["particles_per_world"] > 0 and row["grid"] == "fixed"
    assert [row["profile"] for row in r["training"]] == ["cpu", "report"]
    for row in r["training"]:
        assert "error" not in row, row
        assert row["transitions_per_s"] > 0 and row["device"] == "cpu"
    g = r["graph_capture"]
    assert "error" not in g, g
    assert g["graph_captured"] is False and g["max_wrench_difference"] == 0.0  # off on the CPU: the same path
    (mjw,) = r["mjwarp_host"]
    assert "error" not in mjw, mjw
    assert mjw["environments"] == 4 and mjw["env_steps_per_s"] > 0
    m = r["mpc"]
    assert "error" not in m, m
    assert [row["host_threads"] for row in m["realtime"]] == [1, 2] and m["floor"]["ratio"] > 0
