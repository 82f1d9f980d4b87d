"""Admission checks (section 10.1) and usefulness gates (section 10.3) as small pure functions.

Every gate returns a dict with its value, threshold and verdict, so comparison.json can hold
each one as computed. Inputs are `evaluation.json` family summaries (eval.metrics).
"""

from __future__ import annotations

import math

SOIL_FAMILIES = ("sand", "mud", "mixed_rocks", "sand_mud")


def verdict(name: str, value, threshold, passed: bool, note: str = "") -> dict:
    return {"gate": name, "value": value, "threshold": threshold, "pass": bool(passed), "note": note}


def _bad(v) -> bool:
    return v is None or isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)


def input_problems(families: dict, keys: tuple[str, ...], reference: dict | None = None) -> list[str]:
    """What a gate's input lacks: no soil family, a soil family with no evaluated time, a missing or
    non-finite number, or soil families that differ from the reference's. Empty: the input is whole."""
    soil = soil_families(families)
    out = [] if soil else ["no soil family was evaluated"]
    if reference is not None and set(soil) != set(soil_families(reference)):
        out.append(f"soil families {sorted(soil)} differ from the reference's {sorted(soil_families(reference))}")
    for name, fams in (("", families), ("reference ", reference)) if reference is not None else (("", families),):
        for f in soil_families(fams):
            fam = fams[f]
            if _bad(fam.get("robot_seconds")) or not fam.get("robot_seconds"):
                out.append(f"{name}{f} has no evaluated robot time (no episodes)")
            out += [f"{name}{f}.{k} is missing or not finite" for k in keys if _bad(fam.get(k))]
    return out


def closed(name: str, threshold, problems: list[str]) -> dict:
    """A gate whose input is incomplete fails closed, saying what is missing."""
    return verdict(name, None, threshold, False, "fails closed: " + "; ".join(problems))


def failure_reduction(start: int, candidate: int) -> float | None:
    """Fractional reduction (start - candidate) / start; None when start has no failures."""
    return None if start == 0 else (start - candidate) / start


def soil_families(families: dict) -> list[str]:
    return [f for f in families if f in SOIL_FAMILIES]


def pooled_soil_failures(families: dict) -> int:
    return sum(families[f]["task_failures"] for f in soil_families(families))


def gate_failure_reduction(name: str, start: int, candidate: int, threshold: float) -> dict:
    if _bad(start) or _bad(candidate):
        return closed(name, threshold, [f"failure counts {start!r} -> {candidate!r} are not both numbers"])
    red = failure_reduction(start, candidate)
    if red is None:
        return verdict(name, None, threshold, False, "the reference has no failures: no reduction can be shown")
    return verdict(name, red, threshold, red >= threshold - 1e-12, f"{start} -> {candidate}")


def gate_families_failure_reduction(name: str, start: dict, candidate: dict, threshold: float) -> dict:
    """Pooled soil failures, start versus candidate, over the same soil families."""
    problems = input_problems(candidate, ("task_failures",), start)
    if problems:
        return closed(name, threshold, problems)
    return gate_failure_reduction(name, pooled_soil_failures(start), pooled_soil_failures(candidate), threshold)


def gate_ground_failures(families: dict, maximum: int = 0) -> dict:
    g = families.get("ground")
    if g is None:
        return closed("zero_ground_failures", maximum, ["no ground family was evaluated"])
    n = g.get("task_failures")
    if _bad(n) or _bad(g.get("robot_seconds")) or not g.get("robot_seconds"):
        return closed("zero_ground_failures", maximum, ["the ground family has no episodes or no failure count"])
    return verdict("zero_ground_failures", n, maximum, n <= maximum)


def gate_no_rmse_regression(start: dict, candidate: dict, tolerance: float = 0.0) -> dict:
    problems = input_problems(candidate, ("root_rmse_m", "planar_velocity_rmse_mps"), start)
    if problems:
        return closed("no_rmse_regression", tolerance, problems)
    worse = {}
    for f in soil_families(candidate):
        for k in ("root_rmse_m", "planar_velocity_rmse_mps"):
            if candidate[f][k] > start[f][k] + tolerance:
                worse[f"{f}.{k}"] = [start[f][k], candidate[f][k]]
    return verdict("no_rmse_regression", worse, tolerance, not worse,
                   "per soil family, root and planar-velocity RMSE versus the reference")


def gate_exposure(families: dict, fraction: float) -> dict:
    problems = input_problems(families, ("soil_contact_s",))
    if problems:
        return closed("material_exposure", fraction, problems)
    share = {f: families[f]["soil_contact_s"] / families[f]["robot_seconds"] for f in soil_families(families)}
    return verdict("material_exposure", share, fraction, all(v >= fraction - 1e-12 for v in share.values()),
                   "material contact time / robot time per soil family")


def gate_full_reference_contact(families: dict, minimum: int = 1) -> dict:
    problems = input_problems(families, ("full_references_with_contact",))
    if problems:
        return closed("full_reference_with_contact", minimum, problems)
    n = {f: families[f]["full_references_with_contact"] for f in soil_families(families)}
    return verdict("full_reference_with_contact", n, minimum, all(v >= minimum for v in n.values()),
                   "full references from time zero, no failure, >= 1 s material contact")


def gate_tracking_retained(baseline: dict, candidate: dict) -> dict:
    """Admission: per soil family root RMSE no worse than at the original depth."""
    problems = input_problems(candidate, ("root_rmse_m",), baseline)
    if problems:
        return closed("tracking_retained", 0.0, problems)
    worse = {f: [baseline[f]["root_rmse_m"], candidate[f]["root_rmse_m"]] for f in soil_families(candidate)
             if candidate[f]["root_rmse_m"] > baseline[f]["root_rmse_m"]}
    return verdict("tracking_retained", worse, 0.0, not worse, "per soil family root RMSE versus the original depth")


def usefulness_gates(start: dict, candidate: dict, g: dict) -> list[dict]:
    """The five section-10.3 gates for a candidate's families against the start's."""
    return [
        gate_families_failure_reduction("soil_failure_reduction", start, candidate, g["soil_failure_reduction"]),
        gate_ground_failures(candidate, g["ground_failures_max"]),
        gate_no_rmse_regression(start, candidate, g["rmse_regression_tolerance"]),
        gate_exposure(candidate, g["exposure_fraction"]),
        gate_full_reference_contact(candidate, g["full_references_with_contact_min"]),
    ]


def admission_checks(original: dict, candidate: dict, a: dict) -> list[dict]:
    """Section 10.1: a practice depth for the unchanged starting policy."""
    return [
        gate_families_failure_reduction("soil_failure_reduction", original, candidate, a["soil_failure_reduction"]),
        gate_ground_failures(candidate, a["ground_failures_max"]),
        gate_tracking_retained(original, candidate),
        gate_exposure(candidate, a["exposure_fraction"]),
        gate_full_reference_contact(candidate, a["full_references_with_contact_min"]),
    ]


def curriculum_benefit(scheduled: dict, direct: dict, threshold: float) -> dict:
    return gate_families_failure_reduction("curriculum_benefit", direct, scheduled, threshold)
