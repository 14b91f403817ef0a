"""What `pip install .` gives: a real wheel built from the working tree carries every package, the
detector weights and the named data, and runs from outside the checkout; the declared numpy floor covers
the numpy API the code uses. (.ci/wheel_check goes further: a fresh venv and a deployable episode.)"""

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests.conftest import REPO

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (pytest depends on tomli there)
    import tomli as tomllib

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
# numpy functions that are newer than numpy 1.26 -> the first release that has them
NUMPY_SINCE = {
    "bitwise_count": (2, 0),
    "trapezoid": (2, 0),
    "vecdot": (2, 0),
    "matrix_transpose": (2, 0),
    "unstack": (2, 1),
    "cumulative_sum": (2, 1),
    "cumulative_prod": (2, 1),
}


def _package_dirs() -> dict[str, Path]:
    return {name: REPO / d for name, d in PYPROJECT["tool"]["setuptools"]["package-dir"].items()}


def _numpy_floor() -> tuple[int, ...]:
    (spec,) = [d for d in PYPROJECT["project"]["dependencies"] if re.match(r"numpy\b", d)]
    m = re.search(r">=\s*([\d.]+)", spec)
    assert m, f"numpy requirement {spec!r} has no >= floor"
    return tuple(int(p) for p in m.group(1).split("."))


def test_the_numpy_floor_covers_the_numpy_api_the_code_uses():
    floor = _numpy_floor()
    used: dict[str, str] = {}
    for folder in {p.resolve() for p in _package_dirs().values()}:
        for src in folder.rglob("*.py"):
            for name in re.findall(r"\b(?:np|numpy)\.(\w+)\(", src.read_text(encoding="utf-8")):
                if name in NUMPY_SINCE:
                    used.setdefault(name, str(src.relative_to(REPO)))
    assert "bitwise_count" in used  # tracker/association.py; the table above is what this test knows
    for name, where in used.items():
        need = NUMPY_SINCE[name]
        assert floor >= need, (
            f"{where} uses np.{name} (numpy >= {'.'.join(map(str, need))}) but pyproject.toml allows "
            f"numpy>={'.'.join(map(str, floor))}"
        )


def _tree_copy(dest: Path) -> Path:
    """The working tree's tracked and untracked-but-not-ignored files (what a clean clone plus the
    session's new files holds), copied so that building leaves no build/ or egg-info in the checkout."""
    files = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
    ).stdout.split(b"\0")
    for rel in filter(None, (f.decode() for f in files)):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            (dest / rel).write_bytes(src.read_bytes())
    return dest


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if subprocess.run(["git", "rev-parse"], cwd=REPO, capture_output=True).returncode != 0:
        pytest.skip("needs the git checkout (it builds the wheel from the tracked files)")
    src = _tree_copy(tmp_path_factory.mktemp("src"))
    out = tmp_path_factory.mktemp("dist")
    # No build isolation: the installed setuptools builds it offline, in seconds.
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "wheel",
        "--no-deps",
        "--no-build-isolation",
        "-q",
        "-w",
        str(out),
        ".",
    ]
    subprocess.run(cmd, cwd=src, check=True, capture_output=True, timeout=600)
    (whl,) = out.glob("insertkit-*.whl")
    return whl


def test_the_wheel_carries_every_package_the_weights_and_the_named_data(wheel):
    from insertkit.tracker.learned import BIAS_FILE, HEAD_FILE, TRUNK_FILE

    names = set(zipfile.ZipFile(wheel).namelist())
    for f in (TRUNK_FILE, HEAD_FILE, BIAS_FILE):
        assert f"insertkit/tracker/weights/{f}" in names
    assert "insertkit/datasets/index.json" in names and "insertkit/datasets/aic_sample_config.yaml" in names
    for s in (REPO / "datasets" / "validation").glob("*/set.yaml"):
        assert f"insertkit/datasets/validation/{s.parent.name}/set.yaml" in names
    # every folder with an __init__.py under a mapped package is in the wheel (a new subpackage left out
    # of pyproject's `packages` would install without its code)
    for pkg, folder in _package_dirs().items():
        for init in folder.rglob("__init__.py"):
            rel = init.parent.relative_to(folder)
            dotted = ".".join((pkg, *rel.parts))
            assert f"{dotted.replace('.', '/')}/__init__.py" in names, f"{dotted} is not packaged"


def test_the_unpacked_wheel_finds_its_data_by_name_outside_the_checkout(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    work = tmp_path / "empty"
    work.mkdir()
    # PYTHONPATH puts the unpacked wheel before the editable install, so `insertkit` is the wheel's.
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl"}
    cmd = [sys.executable, "-m", "insertkit.tools.cli", "datasets", "--json", "d.json"]
    proc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = json.loads((work / "d.json").read_text())
    assert Path(doc["root"]) == site / "insertkit" / "datasets"
    for r in doc["resources"]:
        assert Path(r["path"]).is_relative_to(site) and Path(r["path"]).exists(), r
