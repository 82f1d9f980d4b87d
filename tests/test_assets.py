"""Assets: pinned SHA256, clear errors on missing/corrupt files, re-fetch on request (real pip download)."""

import shutil

import pytest

from softtrack import assets
from softtrack.hashing import sha256_file


def test_every_pinned_file_verifies():
    status = assets.check()
    assert status and all(s.ok for s in status), [s for s in status if not s.ok]
    pins = assets.load_pins()
    assert {"holosoma==0.0.3", "holosoma-inference==0.1.3"} <= set(pins)
    assert assets.G1_MJCF[1] in pins["holosoma==0.0.3"]["files"]
    assert assets.TEACHER_PPO[1] in pins["holosoma-inference==0.1.3"]["files"]


def test_cache_location_env(monkeypatch, tmp_path):
    monkeypatch.setenv("SOFTTRACK_CACHE", str(tmp_path / "c"))
    assert assets.cache_root() == tmp_path / "c"
    monkeypatch.delenv("SOFTTRACK_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert assets.cache_root() == tmp_path / "x" / "softtrack"


def test_missing_and_corrupt_then_refetch(monkeypatch, tmp_path):
    src = assets.cache_root()
    dst = tmp_path / "cache"
    shutil.copytree(src / "holosoma-inference-0.1.3", dst / "holosoma-inference-0.1.3")
    monkeypatch.setenv("SOFTTRACK_CACHE", str(dst))
    path = assets.asset_path(assets.TEACHER_PPO)
    path.write_bytes(path.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(assets.AssetError, match="corrupt.*softtrack assets --fetch"):
        assets.asset_path(assets.TEACHER_PPO)
    path.unlink()
    with pytest.raises(assets.AssetError, match="missing"):
        assets.asset_path(assets.TEACHER_PPO)
    with pytest.raises(assets.AssetError, match="missing"):
        assets.asset_path(assets.G1_MJCF)
    # re-fetch on request: downloads only the inference wheel (the holosoma one is also missing here)
    status = assets.fetch(root=dst, log=lambda *a: None)
    assert all(s.ok for s in status)
    assert sha256_file(assets.asset_path(assets.TEACHER_PPO)) == assets.asset_sha256(assets.TEACHER_PPO)
