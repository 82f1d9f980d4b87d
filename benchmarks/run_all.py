"""Run every benchmarks/bench_*.py, each in its own process (so one benchmark's threads, caches
and compiled kernels cannot slow the next), print their ratios, write one results JSON
(runs/bench/results.json) and exit 1 only if a target is missed (2 if a benchmark crashed).

``--device cpu|cuda|cuda:N`` (``make bench DEVICE=cuda:0``) goes to every benchmark whose ``main``
takes a device (MPM, surrogate, training); the others have no device part (MuJoCo C, ONNX Runtime's
CPU provider, NumPy, software rendering). results.json records each benchmark's device."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ONE = """
import importlib.util, inspect, sys
from softtrack.provenance import write_json
spec = importlib.util.spec_from_file_location("bench", sys.argv[1])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
takes = "device" in inspect.signature(mod.main).parameters
res = mod.main(device=sys.argv[3]) if takes else mod.main()
res["device"] = sys.argv[3] if takes else "cpu (no device part)"
write_json(sys.argv[2], res)
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N: the soil kernels' and networks' device")
    device = ap.parse_args(argv).device
    from softtrack.soil.config import check_device

    try:
        check_device(device)
    except ValueError as e:
        ap.error(str(e))
    here = Path(__file__).parent
    results, missed, crashed = {}, [], []
    for path in sorted(here.glob("bench_*.py")):
        print(f"== {path.stem}", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "result.json"
            proc = subprocess.run([sys.executable, "-c", ONE, str(path), str(out), device])
            if proc.returncode != 0 or not out.exists():
                crashed.append(path.stem)
                results[path.stem] = {"error": f"exit status {proc.returncode}"}
                continue
            res = json.loads(out.read_text())
        results[path.stem] = res
        if not res.get("pass", True):
            missed.append(path.stem)
    from softtrack.provenance import versions, write_json

    target = Path("runs/bench/results.json")
    write_json(target, {"results": results, "missed": missed, "crashed": crashed, "device": device,
                        "versions": versions()})
    print(json.dumps(results, indent=1))
    print(f"wrote {target}; targets missed: {missed or 'none'}; crashed: {crashed or 'none'}")
    return 2 if crashed else 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
