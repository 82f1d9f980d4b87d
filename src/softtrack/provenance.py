"""Run directories, receipts and hashes: every result traceable to config, code, data, assets."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from softtrack.hashing import sha256_bytes, sha256_file

PACKAGES = ("softtrack", "numpy", "scipy", "mujoco", "onnxruntime", "onnx", "torch", "warp-lang", "newton",
            "tyro", "rich", "matplotlib", "tensorboardX")


def _jsonable(o):
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {f.name: _jsonable(getattr(o, f.name)) for f in dataclasses.fields(o)}
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return o


jsonable = _jsonable  # a config or result as plain JSON types (what write_json writes)


def _file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give a new file (0o666 less the umask): mkstemp makes 0o600,
    which a colleague, a shared results folder or a web server serving the pages cannot read."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file so that a reader (or a crash at any moment) sees the old file or the new one,
    never a torn one: a unique temporary name in the same folder, fsync, rename, fsync the folder.
    The file gets the umask's usual mode, as a plain write would."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), _file_mode())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_json(path: Path, obj) -> None:
    """JSON, written atomically (atomic_write_bytes)."""
    atomic_write_text(path, json.dumps(_jsonable(obj), indent=1, allow_nan=True) + "\n")


def write_verified(path: Path, data: bytes, record_path: Path, record: dict) -> str:
    """Write ``data`` to ``path`` and a record of its SHA256 to ``record_path`` (a resume point and the JSON that
    vouches for it), so that a kill at any moment leaves a pair that verifies (``verified``): the record comes
    first, naming the new file's digest and the digest of the file it is about to replace; then the file.
    Killed in between, the old file is still there and the record vouches for it too. (The other order left,
    after a kill between the two writes, a new file that its old record refused.) Returns the new digest."""
    path, record_path = Path(path), Path(record_path)
    digest = sha256_bytes(data)
    previous = None  # the file now there, only if its own record vouched for it (not an edited or stray file)
    if path.is_file() and record_path.is_file():
        with contextlib.suppress(OSError, ValueError):
            old, current = json.loads(record_path.read_text()), sha256_file(path)
            if isinstance(old, dict) and current in _vouched(old):
                previous = current
    write_json(record_path, {**record, "sha256": digest, "previous_sha256": previous})
    atomic_write_bytes(path, data)
    return digest


def _vouched(record: dict) -> set[str]:
    return {record.get("sha256"), record.get("previous_sha256")} - {None}


def verified(path: Path, record: dict) -> bool:
    """Whether the file at ``path`` is one that its record (from ``write_verified``) vouches for."""
    return Path(path).is_file() and sha256_file(path) in _vouched(record)


def save_figure(fig, path: Path, **kwargs) -> None:
    """A matplotlib figure, rendered in memory and written atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", **kwargs)
    atomic_write_bytes(path, buf.getvalue())


def save_npz(path: Path, **arrays) -> None:
    """A compressed npz (no pickled objects), written atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def append_jsonl(f, obj) -> None:
    f.write(json.dumps(_jsonable(obj)) + "\n")
    f.flush()


def versions() -> dict:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = None
    return out


def source_hashes() -> dict:
    root = Path(__file__).resolve().parent
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.suffix in (".py", ".json") and "__pycache__" not in p.parts:
            out[str(p.relative_to(root))] = sha256_file(p)
    return out


def git_revision() -> dict:
    root = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=root, capture_output=True,
                               text=True, timeout=10)
        if rev.returncode == 0:
            return {"revision": rev.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        pass
    return {"revision": None, "dirty": None}


def finished_run(path: Path) -> bool:
    """Does ``path`` hold a run that finished (receipt.json with exit status ok)?"""
    receipt = Path(path) / "receipt.json"
    try:
        return json.loads(receipt.read_text()).get("exit_status") == "ok"
    except (OSError, ValueError, AttributeError):
        return False


RUN_SUBFOLDERS = ("checkpoints", "tb", "figures")  # what a run writes below its folder


def claim_run_dir(path: Path, force: bool) -> None:
    """Refuse to overwrite a finished run unless ``force``; with it, the old run's files (and its
    own subfolders: checkpoints, tb, figures) are removed first so no stale file stays; other
    folders inside (another run nested there, e.g. the demo's) are left alone."""
    from softtrack.errors import InputError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"--out {path} is a file, not a run directory; choose another --out")
    if finished_run(path):
        if not force:
            raise InputError(f"--out {path} already holds a finished run; use --force to replace it, or another --out")
        for child in path.iterdir():
            if child.is_dir() and child.name in RUN_SUBFOLDERS:
                shutil.rmtree(child)
            elif not child.is_dir():
                child.unlink()


class RunDir:
    """One folder per command that produces results: config.json, receipt.json, results, logs.

    A folder holding a finished run is never overwritten unless the config says ``force``."""

    def __init__(self, path: Path, command: str, config):
        self.path = Path(path)
        claim_run_dir(self.path, bool(getattr(config, "force", False)))
        self.path.mkdir(parents=True, exist_ok=True)
        self.command = command
        self.t0 = time.time()
        self.receipt = {"command": command, "argv": sys.argv, "started_unix": self.t0, "versions": versions(),
                        "git": git_revision(), "source_sha256": source_hashes(), "exit_status": None}
        write_json(self.path / "config.json", config)

    def log_path(self, name: str) -> Path:
        return self.path / name

    def finish(self, status: str, **extra) -> None:
        self.receipt.update(extra)
        self.receipt["exit_status"] = status
        self.receipt["finished_unix"] = time.time()
        self.receipt["wall_time_s"] = round(time.time() - self.t0, 3)
        write_json(self.path / "receipt.json", self.receipt)

