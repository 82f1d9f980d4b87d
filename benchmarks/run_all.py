"""Run every benchmarks/bench_*.py in one process and print their ratios; exit 1 if a target fails."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path


def main() -> int:
    here = Path(__file__).parent
    results, ok = {}, True
    for path in sorted(here.glob("bench_*.py")):
        print(f"== {path.stem}")
        spec = importlib.util.spec_from_file_location(path.stem, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        res = mod.main()
        results[path.stem] = res
        ok &= bool(res.get("pass", True))
    print(json.dumps(results, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
