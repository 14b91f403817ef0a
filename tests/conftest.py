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


@pytest.fixture
def one_torch_thread():
    """One torch thread: on a shared 2-core machine two OpenMP threads spin against other work, and the
    small updates of the RL tests gain nothing from a second thread."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
