"""Run directories, receipts and hashes: every result traceable to config, code, data, assets."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np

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


def write_json(path: Path, obj) -> None:
    """Write atomically (temp file + rename): a crash never leaves a half-written result."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(_jsonable(obj), indent=1, allow_nan=True) + "\n")
    os.replace(tmp, path)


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
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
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


class RunDir:
    """One folder per command that produces results: config.json, receipt.json, results, logs."""

    def __init__(self, path: Path, command: str, config):
        self.path = Path(path)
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
        self.receipt["wall_time_s"] = round(time.time() - self.t0, 3)
        write_json(self.path / "receipt.json", self.receipt)


def sha256_json(obj) -> str:
    return hashlib.sha256(json.dumps(_jsonable(obj), sort_keys=True).encode()).hexdigest()
