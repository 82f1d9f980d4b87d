"""Shared fixtures: the real assets (fetched by `make test` before pytest runs)."""

from __future__ import annotations

import numpy as np
import pytest

from softtrack import assets


@pytest.fixture(scope="session")
def teacher():
    from softtrack.teacher import OnnxTeacher

    return OnnxTeacher()


@pytest.fixture(scope="session")
def g1_model():
    from softtrack.host.scene import build_model

    return build_model()


@pytest.fixture(scope="session")
def embedded_clip():
    from softtrack.motion.extract import load_embedded_clip

    return load_embedded_clip()


@pytest.fixture(scope="session")
def holosoma_clip_path():
    return assets.asset_path(assets.CLIP_LARGEBOX)


def save_npz(path, **arrays):
    np.savez(path, **arrays)
    return path
