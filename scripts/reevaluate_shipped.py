"""Re-run a shipped policy's recorded judgement (the evaluation its NAME.json records, and the paired seed-41 and
reserved-window confirmations where recorded) with today's code, and write the new numbers and gate verdicts into
NAME.json, keeping the old ones under ``superseded`` with the reason. The checkpoint is not touched.

    python scripts/reevaluate_shipped.py soil-residual-v1 soil-residual-v2 \\
        --why "random streams follow the episode (2026-12-22)"

Used when a change of the evaluation itself (not of the policy) moves every number, so that the shipped record
and `tests/test_shipped_policy.py` describe what `softtrack evaluate` gives today.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from softtrack.eval.evaluate import EvaluateConfig, run_evaluation
from softtrack.policy.checkpoint import SHIPPED_DIR
from softtrack.provenance import git_revision, write_json
from softtrack.soil.config import SoilConfig
from softtrack.soil.surrogate import SurrogateConfig
from softtrack.study.gates import usefulness_gates

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ship_policy import REPORT_GATES, family_table  # noqa: E402  (the shipping script's own tables)


def evaluate(name: str, policy: str, seed: int, clips, families, preset: str, duration: float, tmp: Path) -> dict:
    soil = SoilConfig(backend="surrogate", surrogate=SurrogateConfig(preset=preset))
    cfg = EvaluateConfig(policy=policy, families=tuple(families), clips=tuple(clips), seed=seed, duration=duration,
                         soil=soil, out=tmp / f"{name}_{policy}_{seed}_{clips[0]}", force=True)
    res = run_evaluation(cfg, progress=False)
    return {k: v for k, v in res.items() if not k.startswith("_")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="+", help="shipped policy names (data/policies/NAME.json)")
    ap.add_argument("--why", required=True, help="why the evaluation's numbers moved (recorded)")
    a = ap.parse_args()
    rev = git_revision()
    for name in a.names:
        path = SHIPPED_DIR / f"{name}.json"
        rec = json.loads(path.read_text())
        ev = rec["evaluation"]
        fams = list(ev["candidate"])
        old = {k: rec.get(k) for k in ("evaluation", "gates", "passes_all_gates", "gates_failed", "paired", "reserved")}
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
            dev = [f"dev:{c}" for c in ev["clips"]]
            start = evaluate(name, "teacher", ev["seed"], dev, fams, ev["surrogate_preset"], ev["duration_per_clip_s"], tmp)
            cand = evaluate(name, name, ev["seed"], dev, fams, ev["surrogate_preset"], ev["duration_per_clip_s"], tmp)
            rec["evaluation"] = {**ev, "start": family_table(start), "candidate": family_table(cand)}
            gates = usefulness_gates(start["families"], cand["families"], REPORT_GATES)
            rec.update({"gates": gates, "passes_all_gates": all(g["pass"] for g in gates),
                        "gates_failed": [g["gate"] for g in gates if not g["pass"]]})
            for sec, set_name in (("paired", "dev"), ("reserved", "reserved")):
                c = rec.get(sec)
                if not c:
                    continue
                clips = [f"{set_name}:{x}" for x in c["clips"]]
                ps = evaluate(name, "teacher", c["seed"], clips, fams, ev["surrogate_preset"], ev["duration_per_clip_s"], tmp)
                pc = evaluate(name, name, c["seed"], clips, fams, ev["surrogate_preset"], ev["duration_per_clip_s"], tmp)
                rec[sec] = {**c, "start": family_table(ps), "candidate": family_table(pc),
                            "gates": usefulness_gates(ps["families"], pc["families"], REPORT_GATES)}
        rec.setdefault("superseded", []).append({"why": a.why, "replaced_unix": time.time(),
                                                 "replaced_date": time.strftime("%Y-%m-%d"), "old": old})
        rec["re_evaluated"] = {"date": time.strftime("%Y-%m-%d"), "code_revision": rev["revision"],
                               "dirty": rev["dirty"], "why": a.why}
        write_json(path, rec)
        t, c = (sum(rec["evaluation"][w][f]["task_failures"] for f in fams if f != "ground") for w in ("start", "candidate"))
        print(f"{name}: pooled soil failures {t} -> {c} at seed {ev['seed']}; gates failed {rec['gates_failed']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
