import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before any test imports mujoco

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLE_CONFIG = REPO / "datasets" / "aic_sample_config.yaml"


@pytest.fixture(scope="session")
def sample_trials():
    from insertkit.board.config import load_trials

    return load_trials(SAMPLE_CONFIG)
