"""Shared fixtures: where the DeepMimic data lives, and small synthetic clips."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Offscreen rendering on CPU-only machines; an explicit setting wins.
os.environ.setdefault("MUJOCO_GL", "egl")

REPO_ROOT = Path(__file__).resolve().parent.parent
DEEPMIMIC_DIR = Path(os.environ.get("SB3_TEMPO_DEEPMIMIC", REPO_ROOT.parent / "shared" / "deepmimic"))


@pytest.fixture(scope="session")
def deepmimic_dir() -> Path:
    """The shared DeepMimic folder (characters/, motions/); tests that need it skip loudly without it."""
    if not (DEEPMIMIC_DIR / "motions").is_dir():
        pytest.skip(f"DeepMimic data not found at {DEEPMIMIC_DIR} (set SB3_TEMPO_DEEPMIMIC)")
    return DEEPMIMIC_DIR


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small nets train faster on one thread than on two contended ones; restores the count after."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
