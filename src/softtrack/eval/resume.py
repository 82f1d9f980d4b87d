"""Resume points of an evaluation: OUT/resume.pkl (the runner's snapshot, the episodes ended so far and the
settings) with its SHA256 in OUT/resume.json, both written atomically, the record first (a kill between the two
writes leaves the previous resume point, which the record still vouches for: ``provenance.write_verified``).

resume.pkl holds our own Python objects (random states, dataclasses), so it is unpickled in full, and only
after its SHA256 matches the one resume.json recorded when it was written: a changed or truncated file is
refused in one line. A run restored from it steps exactly as the uninterrupted run did from that step.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import fields, replace
from pathlib import Path

from softtrack.errors import InputError
from softtrack.provenance import jsonable, verified, write_verified

FORMAT = "softtrack-evaluate-resume-v1"
# settings that say how a run goes, not what it computes: a resumed run may change them
HOW = ("out", "force", "resume", "host_threads", "checkpoint_every_s")


class ResumeInputError(InputError):
    pass


def save(out: Path, cfg, runner_snapshot: dict, episodes: list[dict]) -> None:
    data = pickle.dumps({"format": FORMAT, "config": cfg, "runner": runner_snapshot, "episodes": list(episodes)},
                        protocol=pickle.HIGHEST_PROTOCOL)
    write_verified(Path(out) / "resume.pkl", data, Path(out) / "resume.json",
                   {"format": FORMAT, "steps_done": runner_snapshot["steps_done"]})


def load(run_dir: Path) -> dict:
    path, meta_path = Path(run_dir) / "resume.pkl", Path(run_dir) / "resume.json"
    if not path.is_file():
        raise ResumeInputError(f"--resume {run_dir}: no resume.pkl there (no resume point was written: the run "
                               "finished, never reached one, or its soil or policy cannot snapshot)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise ResumeInputError(f"--resume {run_dir}: resume.json is missing or unreadable ({e}); start a new run") from None
    if meta.get("format") != FORMAT or not verified(path, meta):
        raise ResumeInputError(f"--resume {run_dir}: resume.pkl does not match the SHA256 in resume.json (changed or "
                               "truncated); start a new run") from None
    return pickle.loads(path.read_bytes())


def remove(out: Path) -> None:
    for name in ("resume.pkl", "resume.json"):
        (Path(out) / name).unlink(missing_ok=True)


def resumed_config(given, recorded, default):
    """The interrupted run's settings, with the given run's settings of HOW. A setting given on the command
    line that differs both from the default and from the recorded one is refused (it would change the result)."""
    g, r, d = jsonable(given), jsonable(recorded), jsonable(default)
    for f in fields(given):
        k = f.name
        if k not in HOW and g[k] != r[k] and g[k] != d[k]:
            raise ResumeInputError(f"--resume {given.resume}: --{k.replace('_', '-')} differs from the interrupted "
                                   f"run's ({r[k]!r}); leave it out (a resumed run keeps its settings)")
    return replace(recorded, out=given.resume, resume=given.resume, force=False, host_threads=given.host_threads,
                   checkpoint_every_s=given.checkpoint_every_s)
