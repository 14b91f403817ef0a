"""The layers of ../shared/design.md as a check: every module's imports, read with `ast` (nothing is
imported), against what its layer may import. Lower layers never import higher ones; the deployable
policies and the RL core never import the simulator; the tracker core never imports tracker/synth or the
simulator; scoring imports no MuJoCo.

A module-level, function-level or TYPE_CHECKING import counts the same: each is a dependency a reader
(and a real cell without MuJoCo) has to carry.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.conftest import REPO

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = "insertkit"
SIM = "insertkit.sim"
# Third-party modules that are the simulator: importing one is importing the sim layer.
SIMULATOR_LIBS = {"mujoco"}

# design.md's "may import", one entry per layer (the root is the transforms, errors, atomic writes and the
# numpy-only api). A layer may also import whatever the layers it names may import (closure below).
MAY_IMPORT: dict[str, set[str]] = {
    ROOT: set(),
    "insertkit.board": {ROOT},
    "insertkit.scoring": {"insertkit.board"},
    "insertkit.calib": {ROOT},
    "insertkit.calib.synth": {"insertkit.calib", SIM},
    "insertkit.geometry_ctrl": {"insertkit.board", "insertkit.calib"},
    SIM: {"insertkit.board", "insertkit.calib", "insertkit.geometry_ctrl", "insertkit.scoring"},
    "insertkit.tracker": {"insertkit.board", "insertkit.calib"},
    "insertkit.tracker.synth": {"insertkit.tracker", SIM},
    "insertkit.lastmile.rl": {ROOT},
    "insertkit.lastmile": {ROOT, "insertkit.geometry_ctrl", "insertkit.lastmile.rl"},
    "insertkit.lastmile.training": {"insertkit.lastmile", "insertkit.tracker.synth", "insertkit.calib.synth"},
    "insertkit.episodes": {"insertkit.lastmile.training"},
    "insertkit.aic": {"insertkit.episodes"},
    "insertkit.tools": {"insertkit.aic", "insertkit.episodes"},
    "insertkit.datasets": set(),
}

# (importing module, imported module) -> why it is allowed for now. Each is a known debt, named here so
# that it shows in review instead of passing silently; remove the entry with the import.
EXCEPTIONS: dict[tuple[str, str], str] = {}


def _closure(layer: str) -> set[str]:
    seen, todo = {layer}, [layer]
    while todo:
        for dep in MAY_IMPORT[todo.pop()] | {ROOT}:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def layer_of(module: str) -> str | None:
    """The most specific layer a module belongs to (insertkit.tracker.synth.scenes -> tracker.synth)."""
    top = module.split(".")[0]
    if top in SIMULATOR_LIBS:
        return SIM
    if top != ROOT:
        return None
    best = None
    for layer in MAY_IMPORT:
        if (module == layer or module.startswith(layer + ".")) and (best is None or len(layer) > len(best)):
            best = layer
    return best


@dataclass(frozen=True)
class Module:
    name: str
    path: Path


def project_modules() -> list[Module]:
    """Every module of the installed package, named as it is imported (from pyproject's package-dir; a
    subfolder with an ``__init__.py`` is a subpackage even where package-dir does not name it)."""
    package_dir = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    modules = {}
    for package, folder in package_dir.items():
        root = REPO / folder
        for path in root.rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            if not all((root / Path(*parts[:i]) / "__init__.py").is_file() for i in range(1, len(parts))):
                continue  # a folder of scripts or data, not a subpackage
            name = ".".join((package, *parts[:-1], *(() if parts[-1] == "__init__" else parts[-1:])))
            modules.setdefault(name, Module(name, path))
    return sorted(modules.values(), key=lambda m: m.name)


def imports_of(module: Module, known: set[str]) -> set[str]:
    """The modules `module` imports, resolved (relative imports, `from pkg import submodule`)."""
    tree = ast.parse(module.path.read_text(), filename=str(module.path))
    package = module.name if module.path.stem == "__init__" else module.name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                found.add(sub if sub in known else source)
    return found


def violations(modules: list[Module], known: set[str] | None = None) -> list[str]:
    """Every import of ``modules`` against its layer; ``known``: the module names a ``from pkg import x``
    may resolve to (default: ``modules``' own)."""
    known = known if known is not None else {m.name for m in modules}
    out = []
    for module in modules:
        layer = layer_of(module.name)
        assert layer is not None, f"{module.name} is in no layer of MAY_IMPORT: add its package there"
        allowed = _closure(layer)
        for imported in sorted(imports_of(module, known)):
            target = layer_of(imported)
            if target is None or target in allowed or (module.name, imported) in EXCEPTIONS:
                continue
            out.append(f"{module.name} ({layer}) imports {imported} ({target})")
    return out


MODULES = project_modules()


def test_every_module_is_in_a_layer_and_the_list_is_complete():
    names = {m.name for m in MODULES}
    assert {
        "insertkit.api",
        "insertkit.tracker.tracker",
        "insertkit.sim.workcell",
        "insertkit.tools.cli",
    } <= names
    assert all(layer_of(m.name) is not None for m in MODULES)


def test_no_import_runs_against_the_layers():
    assert violations(MODULES) == []


def test_named_exceptions_are_still_needed():
    known = {m.name for m in MODULES}
    by_name = {m.name: m for m in MODULES}
    stale = [pair for pair in EXCEPTIONS if pair[1] not in imports_of(by_name[pair[0]], known)]
    assert stale == [], f"remove these from EXCEPTIONS, the import is gone: {stale}"


@pytest.mark.parametrize(
    ("module", "source", "imported"),
    [
        (
            "insertkit.tracker.probe",
            "from insertkit.sim.workcell import Workcell\n",
            "insertkit.sim.workcell",
        ),
        (
            "insertkit.tracker.probe",
            "from .synth.dataset import read_shard\n",
            "insertkit.tracker.synth.dataset",
        ),
        ("insertkit.scoring.probe", "import mujoco\n", "mujoco"),
        ("insertkit.lastmile.rl.probe", "from insertkit.sim import env\n", "insertkit.sim.env"),
        (
            "insertkit.lastmile.probe",
            "from insertkit.lastmile.training import rollout\n",
            "insertkit.lastmile.training",
        ),
        ("insertkit.lastmile.probe", "import mujoco\n", "mujoco"),
        (
            "insertkit.geometry_ctrl.probe",
            "from insertkit.episodes.staged import run\n",
            "insertkit.episodes.staged",
        ),
        ("insertkit.probe", "from insertkit.tracker import Tracker\n", "insertkit.tracker"),
    ],
)
def test_the_check_catches_each_rule(tmp_path, module, source, imported):
    """Each rule of the docstring, broken once by a module of the layer it binds."""
    path = tmp_path / "probe.py"
    path.write_text(source)
    found = violations([Module(module, path)], known={m.name for m in MODULES} | {module})
    assert len(found) == 1 and found[0].startswith(module) and imported in found[0], found


@pytest.mark.parametrize(
    ("module", "source"),
    [
        ("insertkit.tracker.synth.probe", "from insertkit.sim.workcell import Workcell\n"),
        ("insertkit.calib.synth.probe", "import mujoco\n"),
        ("insertkit.lastmile.training.probe", "from insertkit.sim.env import LastMileEnv\n"),
        ("insertkit.lastmile.probe", "from insertkit.lastmile.rl import sac\n"),
        ("insertkit.episodes.probe", "from insertkit.lastmile.training import rollout\n"),
    ],
)
def test_what_the_layers_allow_passes(tmp_path, module, source):
    path = tmp_path / "probe.py"
    path.write_text(source)
    assert violations([Module(module, path)], known={m.name for m in MODULES} | {module}) == []
