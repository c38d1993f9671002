"""Shared fixtures: where the DeepMimic data lives, and small synthetic clips."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Offscreen rendering on CPU-only machines; an explicit setting wins.
os.environ.setdefault("MUJOCO_GL", "egl")

REPO_ROOT = Path(__file__).resolve().parent.parent
DEEPMIMIC_DIR = Path(os.environ.get("SB3_TEMPO_DEEPMIMIC", REPO_ROOT.parent / "shared" / "deepmimic"))
#: The copy shipped in the package (humanoid3d character, five clips, LICENSE): a fresh clone has it.
PACKAGED_DEEPMIMIC_DIR = REPO_ROOT / "sb3_tempo" / "motion" / "data" / "deepmimic"


@pytest.fixture(scope="session")
def deepmimic_dir() -> Path:
    """The DeepMimic folder (characters/, motions/): ``SB3_TEMPO_DEEPMIMIC`` or ../shared/deepmimic, else the packaged copy."""
    for folder in (DEEPMIMIC_DIR, PACKAGED_DEEPMIMIC_DIR):
        if (folder / "motions").is_dir() and (folder / "characters").is_dir():
            return folder
    pytest.skip(f"DeepMimic data not found at {DEEPMIMIC_DIR} nor {PACKAGED_DEEPMIMIC_DIR}")


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small nets train faster on one thread than on two contended ones; restores the count after."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
