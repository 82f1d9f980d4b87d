"""The package's one SHA-256 helper: files, bytes and canonical JSON.

Run receipts, asset pins, checkpoints, resume files, plans and the terrain map all name their
content by these digests, so there is one way to compute them.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path


def sha256_bytes(data) -> str:
    """Hex digest of bytes (or any buffer: a memoryview, a C-contiguous array's ``.data``)."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex digest of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def sha256_json(obj) -> str:
    """Hex digest of an object's canonical JSON (keys sorted, default separators)."""
    return sha256_bytes(json.dumps(obj, sort_keys=True).encode())


def sha256_parts(parts) -> str:
    """Hex digest of several buffers fed in order (same as hashing their concatenation)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return h.hexdigest()
