"""The checkpoint room: the residual checkpoint's format, saving and loading (with its integrity
checks), the resume state's verified loading, and building the actor (teacher + residual, with the
learning check's optional ankle-pitch handicap). Training, evaluation and assessment all use it."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import torch

from softtrack.errors import InputError
from softtrack.hashing import sha256_bytes, sha256_file
from softtrack.policy.residual import ResidualActor
from softtrack.provenance import atomic_write_bytes, verified

CHECKPOINT_FORMAT = "softtrack-residual-v1"
RESUME_FORMAT = "softtrack-resume-v1"


class CheckpointError(InputError):
    """A checkpoint or resume file that is missing, truncated, foreign or changed."""


def _own_strings(obj):
    """``obj`` with every string in its dicts, lists and tuples a new object of its own. Pickle writes an
    object it has seen before as a reference to it, so whether two equal strings are one object (a
    string literal is, the same string read back from a resume file is not) changed a checkpoint's
    bytes: a resumed run wrote other bytes than the run it continued, with equal contents."""
    if isinstance(obj, str):
        return obj.encode().decode() if len(obj) > 1 else obj  # one-character strings are shared by Python
    if isinstance(obj, dict):
        return {_own_strings(k): _own_strings(v) for k, v in obj.items()}
    if type(obj) in (list, tuple):  # not named tuples or other subclasses
        return type(obj)(_own_strings(v) for v in obj)
    return obj


def to_bytes(obj) -> bytes:
    """torch.save to memory. The same contents give the same bytes however their strings were made
    (``_own_strings``)."""
    buf = io.BytesIO()
    torch.save(_own_strings(obj), buf)
    return buf.getvalue()


def save_bytes(obj, path: Path) -> str:
    """``to_bytes``, then an atomic write; returns the file's SHA256."""
    data = to_bytes(obj)
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


def load_checkpoint(path: Path, what: str = "checkpoint") -> dict:
    """A residual checkpoint: tensors only (``weights_only``, so a file cannot run code), its format
    and its parts checked; a missing, truncated or foreign file is an InputError naming it."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{what} {path}: no such file; give a final.pt from `softtrack train`")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (torch raises many kinds for a bad file: all mean "not a checkpoint")
        raise CheckpointError(f"{what} {path} cannot be read as a checkpoint ({type(e).__name__}: "
                              f"{str(e).splitlines()[0][:120] if str(e) else ''}); is it truncated? "
                              "give a final.pt from `softtrack train`") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        fmt = ck.get("format") if isinstance(ck, dict) else type(ck).__name__
        raise CheckpointError(f"{what} {path} is not a softtrack residual checkpoint (format {fmt!r}); "
                              "give a final.pt from `softtrack train`")
    missing = [k for k in ("residual", "critic", "rollout", "teacher_sha256") if k not in ck]
    if missing:
        raise CheckpointError(f"{what} {path} lacks {missing}; give a final.pt from `softtrack train`")
    return ck


def load_resume_state(run_dir: Path) -> dict:
    """resume.pt holds our own Python objects (config, random states), so it is unpickled in full;
    it is loaded only after its SHA256 matches the one written beside it (resume.json) at save time."""
    path, meta_path = Path(run_dir) / "resume.pt", Path(run_dir) / "resume.json"
    if not path.is_file():
        raise CheckpointError(f"--resume {run_dir}: no resume.pt there (nothing to continue)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"--resume {run_dir}: resume.json is missing or unreadable ({e}); the resume point "
                              "cannot be verified, start a new run") from None
    if meta.get("format") != RESUME_FORMAT or not verified(path, meta):
        raise CheckpointError(f"--resume {run_dir}: resume.pt does not match the SHA256 recorded in resume.json "
                              "(changed or truncated); start a new run") from None
    return torch.load(path, map_location="cpu", weights_only=False)


def ankle_pitch_offset(offset: float) -> np.ndarray:
    """The handicap as a (29,) float32 action vector: ``offset`` on both ankle-pitch outputs."""
    from softtrack.robot import JOINT_NAMES

    return np.array([offset if j.endswith("ankle_pitch_joint") else 0.0 for j in JOINT_NAMES], np.float32)


class HandicappedTeacher(torch.nn.Module):
    """The frozen teacher with a constant added to its ankle-pitch outputs (a correctable handicap)."""

    def __init__(self, teacher: torch.nn.Module, offset: float):
        super().__init__()
        self.inner = teacher
        self.register_buffer("offset", torch.from_numpy(ankle_pitch_offset(offset)))

    def forward(self, obs):
        return self.inner(obs) + self.offset


def build_actor(teacher_module, ankle_offset: float = 0.0, seed: int = 23) -> ResidualActor:
    """Teacher (handicapped if ``ankle_offset``) + the bounded residual, its output layers at zero."""
    teacher = HandicappedTeacher(teacher_module, ankle_offset) if ankle_offset else teacher_module
    return ResidualActor(teacher, zero_base=True, seed=seed)


# ---- policies shipped in the package (data/policies/NAME.pt + NAME.json) ------------------------
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "data" / "policies"


def shipped_policies() -> dict[str, dict]:
    """Name -> provenance record of every policy shipped in the package (its checkpoint's SHA256,
    how it was trained, the study summary and which gates it passes)."""
    out = {}
    for meta in sorted(SHIPPED_DIR.glob("*.json")):
        out[meta.stem] = json.loads(meta.read_text())
    return out


def shipped_policy_path(name: str) -> Path:
    """The checkpoint of a shipped policy, after its SHA256 matches its provenance record."""
    known = shipped_policies()
    if name not in known:
        raise CheckpointError(f"no shipped policy {name!r} (shipped: {', '.join(known) or 'none'})")
    path = SHIPPED_DIR / known[name]["file"]
    if not path.is_file() or sha256_file(path) != known[name]["checkpoint_sha256"]:
        raise CheckpointError(f"shipped policy {name}: {path.name} is missing or does not match the SHA256 in "
                              f"{name}.json; reinstall the package")
    return path
