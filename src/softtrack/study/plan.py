"""Study plans (TOML) and their pre-registration.

`--plan` takes a built-in name (`report`, `tiny`) or a TOML path. The plan, its hash and the
hash of the file it came from go into DIR/preregistration.json before any training; every later
step re-reads the plan file and refuses to run if either hash changed.
"""

from __future__ import annotations

import json
import time
import tomllib
from pathlib import Path

from softtrack.errors import InputError
from softtrack.hashing import sha256_bytes, sha256_file, sha256_json
from softtrack.provenance import atomic_write_text
from softtrack.teacher import DEFAULT_TEACHER

PLANS_DIR = Path(__file__).resolve().parent.parent / "data" / "plans"
BUILTIN = ("report", "tiny", "cpu")
REQUIRED = ("name", "soil", "voxel", "original_depth", "envs", "rollouts_per_phase", "phase_seeds", "arms",
            "evaluation", "admission", "gates", "options", "train_families", "smoke")


class PlanError(InputError):
    """A bad plan, or a plan that changed after pre-registration."""


def plan_path(spec: str) -> Path:
    if spec in BUILTIN:
        return PLANS_DIR / f"{spec}.toml"
    p = Path(spec)
    if not p.is_file():
        raise PlanError(f"--plan {spec!r}: neither a built-in plan ({', '.join(BUILTIN)}) nor a TOML file")
    return p


def canonical_hash(plan: dict) -> str:
    return sha256_json(plan)


def load_plan(spec: str, soil: str | None = None, teacher: str | None = None) -> tuple[dict, Path, str]:
    """(plan, its file, the file's SHA256); ``soil`` overrides the plan's backend, ``teacher`` its teacher
    (both recorded). The plan registers its teacher with the file's SHA256 (the default teacher when
    the plan names none)."""
    path = plan_path(spec)
    raw = path.read_bytes()
    try:
        plan = tomllib.loads(raw.decode())
    except tomllib.TOMLDecodeError as e:
        raise PlanError(f"{path}: {e}") from e
    missing = [k for k in REQUIRED if k not in plan]
    if missing:
        raise PlanError(f"{path}: missing {', '.join(missing)}")
    if soil is not None:
        plan["soil"] = soil
    if plan["soil"] == "surrogate":
        # the soil a surrogate study ran on is part of its registration: a plan without the key gets the
        # package's default preset at registration, so a later change of that default cannot change a
        # registered study (its resume refuses: the plan hash differs)
        from softtrack.soil.surrogate import SurrogateConfig, load_materials

        plan.setdefault("surrogate_preset", SurrogateConfig().preset)
        load_materials(str(plan["surrogate_preset"]))  # an unknown preset is refused before anything runs
    from softtrack.policy.teachers import load_teacher

    if teacher is not None:
        plan["teacher"] = teacher
    plan.setdefault("teacher", DEFAULT_TEACHER)
    plan["teacher_sha256"] = load_teacher(str(plan["teacher"])).sha256  # an unknown teacher is refused here
    sm = plan["smoke"]
    if not (isinstance(sm.get("phases"), int) and sm["phases"] >= 1 and isinstance(sm.get("rollouts_per_phase"), int)
            and sm["rollouts_per_phase"] >= 1):
        raise PlanError(f"{path}: [smoke] needs phases >= 1 and rollouts_per_phase >= 1")
    for arm, a in plan["arms"].items():
        if len(a["depths"]) != len(plan["phase_seeds"]):
            raise PlanError(f"arm {arm}: {len(a['depths'])} depths for {len(plan['phase_seeds'])} phase seeds")
    check_train_table(plan, path)
    return plan, path, sha256_bytes(raw)


TRAIN_KEYS = ("profile", "ppo", "args")


def check_train_table(plan: dict, path: Path) -> None:
    """The optional [train] table: ``profile`` (rl.config.PROFILES), ``ppo`` (PPOConfig fields) and
    ``args`` (further `softtrack train` flags, e.g. a reward profile), checked before anything runs."""
    from dataclasses import fields

    from softtrack.rl.config import PROFILES, PPOConfig

    t = plan.get("train", {})
    bad = [k for k in t if k not in TRAIN_KEYS]
    if bad:
        raise PlanError(f"{path}: [train] has unknown keys {bad}; allowed: {', '.join(TRAIN_KEYS)}")
    if t.get("profile", "report") not in PROFILES:
        raise PlanError(f"{path}: [train] profile {t['profile']!r}: one of {', '.join(PROFILES)}")
    names = {f.name for f in fields(PPOConfig)}
    unknown = [k for k in t.get("ppo", {}) if k not in names]
    if unknown:
        raise PlanError(f"{path}: [train.ppo] has unknown settings {unknown}")
    if not all(isinstance(a, str) for a in t.get("args", [])):
        raise PlanError(f"{path}: [train] args must be a list of strings")


def _flag_value(v) -> list[str]:
    return [str(x) for x in v] if isinstance(v, (list, tuple)) else [str(v)]


def soil_flags(plan: dict) -> list[str]:
    """The plan's surrogate preset as a flag of every phase and evaluation (nothing for other soils)."""
    return ["--surrogate.preset", str(plan["surrogate_preset"])] if plan["soil"] == "surrogate" else []


def teacher_flags(plan: dict) -> list[str]:
    """The plan's teacher as a flag of every phase and evaluation."""
    return ["--teacher", str(plan["teacher"])]


def train_flags(plan: dict) -> list[str]:
    """The [train] table as `softtrack train` flags (in a fixed order, so the argv is stable)."""
    t = plan.get("train", {})
    out = ["--profile", t.get("profile", "report")]
    for k in sorted(t.get("ppo", {})):
        out += [f"--ppo.{k.replace('_', '-')}", *_flag_value(t["ppo"][k])]
    return out + list(t.get("args", []))


def planned_ppo(plan: dict):
    """The PPO settings the plan's phases must run with (section 9's defaults plus [train.ppo])."""
    from dataclasses import replace

    from softtrack.rl.config import PPOConfig

    ppo = dict(plan.get("train", {}).get("ppo", {}))
    if "critic_hidden" in ppo:
        ppo["critic_hidden"] = tuple(ppo["critic_hidden"])
    return replace(PPOConfig(), **ppo)


def _differs(old: dict, record: dict) -> bool:
    return old["plan_sha256"] != record["plan_sha256"] or old["plan_file_sha256"] != record["plan_file_sha256"]


def registered_otherwise(out: Path, spec: str, soil: str | None = None, teacher: str | None = None) -> bool:
    """Whether DIR holds a registration of another plan (or of the same plan under another soil or default
    preset) than ``spec`` would register now: `preregister` would refuse it."""
    target = out / "preregistration.json"
    if not target.exists():
        return False
    plan, _, file_sha = load_plan(spec, soil, teacher)
    return _differs(json.loads(target.read_text()), {"plan_sha256": canonical_hash(plan), "plan_file_sha256": file_sha})


def preregister(out: Path, spec: str, soil: str | None = None, teacher: str | None = None) -> dict:
    """Write DIR/preregistration.json, or check an existing one against the plan (refuse on change)."""
    plan, path, file_sha = load_plan(spec, soil, teacher)
    record = {"plan": plan, "plan_sha256": canonical_hash(plan), "plan_file": str(path), "plan_file_sha256": file_sha,
              "plan_text": Path(path).read_text(), "soil_override": soil, "teacher_override": teacher}
    target = out / "preregistration.json"
    if target.exists():
        old = json.loads(target.read_text())
        if _differs(old, record):
            raise PlanError(f"the plan changed after pre-registration ({target}: plan {old['plan_sha256'][:12]}, now "
                            f"{record['plan_sha256'][:12]}); start a new study directory instead")
        return old
    out.mkdir(parents=True, exist_ok=True)
    record["registered_unix"] = time.time()
    atomic_write_text(target, json.dumps(record, indent=1, sort_keys=True))
    return record


def check_unchanged(out: Path) -> dict:
    """Before every step: the pre-registered plan file must still hash the same."""
    rec = json.loads((out / "preregistration.json").read_text())
    path = Path(rec["plan_file"])
    if not path.exists() or sha256_file(path) != rec["plan_file_sha256"]:
        raise PlanError(f"the plan file {path} changed (or vanished) after pre-registration; refusing to continue")
    return rec
