import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before any test imports mujoco

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLE_CONFIG = REPO / "datasets" / "aic_sample_config.yaml"
# Set by .ci/run: a test whose optional system library is missing fails instead of skipping, so CI cannot
# go green without running it.
REQUIRE_OPTIONAL = "INSERTKIT_REQUIRE_OPTIONAL"


def _open3d_missing() -> str | None:
    """Why open3d cannot be used here (None when it imports): the doctor's probe, so the fix is the same."""
    from insertkit.tools.doctor_cmd import check_open3d

    check = check_open3d()
    return None if check.ok else f"open3d {check.detail}; fix: {check.fix}"


# marker (registered in pyproject.toml) -> probe that tries the real import and says why it failed
OPTIONAL = {"requires_open3d": _open3d_missing}
_missing: dict[str, str | None] = {}


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Skip (or, under INSERTKIT_REQUIRE_OPTIONAL=1, fail) a test whose optional part cannot load. Probed
    once per session and only when a selected test needs it (importing open3d takes a few seconds)."""
    for marker, probe in OPTIONAL.items():
        if item.get_closest_marker(marker) is None:
            continue
        if marker not in _missing:
            _missing[marker] = probe()
        reason = _missing[marker]
        if reason is None:
            continue
        if os.environ.get(REQUIRE_OPTIONAL) == "1":
            pytest.fail(f"{marker}: {reason} ({REQUIRE_OPTIONAL}=1 forbids skipping it)", pytrace=False)
        pytest.skip(f"{marker}: {reason}")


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


def install_plugin_dist(
    tmp_path: Path,
    monkeypatch,
    module: str,
    source: str,
    entry_points: str,
    group: str = "insertkit.lastmile",
) -> None:
    """A distribution holding ``module`` (its ``source``) put on sys.path, declaring ``entry_points``
    (lines ``name = module:Class``) in the entry-point ``group``: a plugin package as a third party
    ships one, found through importlib.metadata."""
    import textwrap

    (tmp_path / f"{module}.py").write_text(textwrap.dedent(source))
    dist = module.replace("_", "-")
    info = tmp_path / f"{module}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{group}]\n{entry_points}")
    monkeypatch.syspath_prepend(str(tmp_path))
