"""Admission checks (section 10.1) and usefulness gates (section 10.3) as small pure functions.

Every gate returns a dict with its value, threshold and verdict, so comparison.json can hold
each one as computed. Inputs are `evaluation.json` family summaries (eval.metrics).
"""

from __future__ import annotations

SOIL_FAMILIES = ("sand", "mud", "mixed_rocks", "sand_mud")


def verdict(name: str, value, threshold, passed: bool, note: str = "") -> dict:
    return {"gate": name, "value": value, "threshold": threshold, "pass": bool(passed), "note": note}


def failure_reduction(start: int, candidate: int) -> float | None:
    """Fractional reduction (start - candidate) / start; None when start has no failures."""
    return None if start == 0 else (start - candidate) / start


def soil_families(families: dict) -> list[str]:
    return [f for f in families if f in SOIL_FAMILIES]


def pooled_soil_failures(families: dict) -> int:
    return sum(families[f]["task_failures"] for f in soil_families(families))


def gate_failure_reduction(name: str, start: int, candidate: int, threshold: float) -> dict:
    red = failure_reduction(start, candidate)
    if red is None:
        return verdict(name, None, threshold, False, "the reference has no failures: no reduction can be shown")
    return verdict(name, red, threshold, red >= threshold - 1e-12, f"{start} -> {candidate}")


def gate_ground_failures(families: dict, maximum: int = 0) -> dict:
    n = families["ground"]["task_failures"] if "ground" in families else 0
    return verdict("zero_ground_failures", n, maximum, n <= maximum)


def gate_no_rmse_regression(start: dict, candidate: dict, tolerance: float = 0.0) -> dict:
    worse = {}
    for f in soil_families(candidate):
        for k in ("root_rmse_m", "planar_velocity_rmse_mps"):
            if candidate[f][k] > start[f][k] + tolerance:
                worse[f"{f}.{k}"] = [start[f][k], candidate[f][k]]
    return verdict("no_rmse_regression", worse, tolerance, not worse,
                   "per soil family, root and planar-velocity RMSE versus the reference")


def gate_exposure(families: dict, fraction: float) -> dict:
    share = {f: families[f]["soil_contact_s"] / families[f]["robot_seconds"] for f in soil_families(families)}
    return verdict("material_exposure", share, fraction, all(v >= fraction - 1e-12 for v in share.values()),
                   "material contact time / robot time per soil family")


def gate_full_reference_contact(families: dict, minimum: int = 1) -> dict:
    n = {f: families[f]["full_references_with_contact"] for f in soil_families(families)}
    return verdict("full_reference_with_contact", n, minimum, all(v >= minimum for v in n.values()),
                   "full references from time zero, no failure, >= 1 s material contact")


def gate_tracking_retained(baseline: dict, candidate: dict) -> dict:
    """Admission: per soil family root RMSE no worse than at the original depth."""
    worse = {f: [baseline[f]["root_rmse_m"], candidate[f]["root_rmse_m"]] for f in soil_families(candidate)
             if candidate[f]["root_rmse_m"] > baseline[f]["root_rmse_m"]}
    return verdict("tracking_retained", worse, 0.0, not worse, "per soil family root RMSE versus the original depth")


def usefulness_gates(start: dict, candidate: dict, g: dict) -> list[dict]:
    """The five section-10.3 gates for a candidate's families against the start's."""
    return [
        gate_failure_reduction("soil_failure_reduction", pooled_soil_failures(start), pooled_soil_failures(candidate),
                               g["soil_failure_reduction"]),
        gate_ground_failures(candidate, g["ground_failures_max"]),
        gate_no_rmse_regression(start, candidate, g["rmse_regression_tolerance"]),
        gate_exposure(candidate, g["exposure_fraction"]),
        gate_full_reference_contact(candidate, g["full_references_with_contact_min"]),
    ]


def admission_checks(original: dict, candidate: dict, a: dict) -> list[dict]:
    """Section 10.1: a practice depth for the unchanged starting policy."""
    return [
        gate_failure_reduction("soil_failure_reduction", pooled_soil_failures(original), pooled_soil_failures(candidate),
                               a["soil_failure_reduction"]),
        gate_ground_failures(candidate, a["ground_failures_max"]),
        gate_tracking_retained(original, candidate),
        gate_exposure(candidate, a["exposure_fraction"]),
        gate_full_reference_contact(candidate, a["full_references_with_contact_min"]),
    ]


def curriculum_benefit(scheduled: dict, direct: dict, threshold: float) -> dict:
    return gate_failure_reduction("curriculum_benefit", pooled_soil_failures(direct), pooled_soil_failures(scheduled),
                                  threshold)
