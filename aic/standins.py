"""The ROS-free stand-in modules a challenge policy imports, visible only inside a run.

`visible(registry)` installs a meta-path finder at the front of `sys.meta_path` that answers exactly the
modules a policy imports (`aic_model.policy`, the `aic_*_interfaces` packages, `geometry_msgs.msg`,
`sensor_msgs.msg`, `std_msgs.msg`, `trajectory_msgs.msg`, `builtin_interfaces.msg`, `rclpy.duration`,
`rclpy.time`, `tf2_ros`), moves any already-imported module of those names aside, and on exit removes
the finder and every stand-in and puts the moved modules back: a real ROS 2 installation is used
again after the run, and never shadowed outside it. Inside the run, any other module of those packages
(`rclpy.node`, `std_srvs.srv`) is a `ModuleNotFoundError` whose one line names it and what is supported.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

from insertkit.aic import rostime, tf
from insertkit.aic.messages import InterfaceRegistry

_POLICY_BASE = Path(__file__).with_name("policy_base.py")


def _namespace(name: str, doc: str, **attrs: object) -> types.ModuleType:
    mod = types.ModuleType(name, doc)
    for key, value in attrs.items():
        setattr(mod, key, value)
    return mod


def _tf2_modules() -> dict[str, Callable[[], types.ModuleType]]:
    exceptions = {
        n: getattr(tf, n)
        for n in (
            "TransformException",
            "LookupException",
            "ConnectivityException",
            "ExtrapolationException",
            "InvalidArgumentException",
            "TimeoutException",
        )
    }
    return {
        "tf2_ros": lambda: _namespace(
            "tf2_ros",
            "insertkit stand-in for tf2_ros",
            Buffer=tf.Buffer,
            TransformListener=tf.TransformListener,
            **exceptions,
        ),
        "tf2_ros.buffer": lambda: _namespace("tf2_ros.buffer", "stand-in", Buffer=tf.Buffer),
        "tf2_ros.transform_listener": lambda: _namespace(
            "tf2_ros.transform_listener", "stand-in", TransformListener=tf.TransformListener
        ),
    }


def module_factories(registry: InterfaceRegistry) -> dict[str, Callable[[], types.ModuleType | None]]:
    """Every stand-in module by name, each built when first imported (None: executed from a file)."""
    out: dict[str, Callable[[], types.ModuleType | None]] = {
        "rclpy": lambda: _namespace("rclpy", "insertkit stand-in for rclpy (time and duration only)"),
        "rclpy.duration": lambda: _namespace("rclpy.duration", "stand-in", Duration=rostime.Duration),
        "rclpy.time": lambda: _namespace(
            "rclpy.time", "stand-in", Time=rostime.Time, Duration=rostime.Duration
        ),
        "aic_model": lambda: _namespace("aic_model", "insertkit stand-in for aic_model"),
        "aic_model.policy": lambda: None,
        **_tf2_modules(),
    }
    for package, kinds in registry.packages().items():
        out[package] = partial(_namespace, package, f"insertkit stand-in for {package}")
        for kind in kinds:
            out[f"{package}.{kind}"] = partial(registry.module, package, kind)
    return out


# Packages (not modules) among the stand-ins: they get a __path__ so their submodules are imported.
def _is_package(name: str, names: set[str]) -> bool:
    return any(other.startswith(name + ".") for other in names)


class UnsupportedStandinError(ModuleNotFoundError):
    """A policy imported a module of a stand-in package that the bridge does not provide."""


class _Loader(importlib.abc.Loader):
    def __init__(self, build: Callable[[], types.ModuleType | None]) -> None:
        self.build = build

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        return self.build()

    def exec_module(self, module: types.ModuleType) -> None:
        pass  # built complete by create_module


class StandinFinder(importlib.abc.MetaPathFinder):
    def __init__(self, registry: InterfaceRegistry) -> None:
        self.factories = module_factories(registry)
        self.names = set(self.factories)
        self.roots = {n.split(".")[0] for n in self.names}

    def supported(self) -> str:
        return ", ".join(sorted(n for n in self.names if not _is_package(n, self.names) or n == "tf2_ros"))

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname.split(".")[0] not in self.roots:
            return None
        if fullname not in self.factories:
            raise UnsupportedStandinError(
                f"the policy imports {fullname!r}, which the AIC bridge does not provide "
                f"(no ROS 2 here); supported: {self.supported()}",
                name=fullname,
            )
        if fullname == "aic_model.policy":  # a fresh module per run, bound to this run's messages
            return importlib.util.spec_from_file_location(fullname, _POLICY_BASE)
        is_pkg = _is_package(fullname, self.names)
        spec = importlib.machinery.ModuleSpec(fullname, _Loader(self.factories[fullname]), is_package=is_pkg)
        if is_pkg:
            spec.submodule_search_locations = []
        return spec


def _under(name: str, roots: set[str]) -> bool:
    return name.split(".")[0] in roots


@contextmanager
def visible(registry: InterfaceRegistry | None = None) -> Iterator[StandinFinder]:
    """The stand-ins are importable inside the block (ahead of anything installed), and gone after it."""
    finder = StandinFinder(registry or InterfaceRegistry())
    saved = {n: m for n, m in sys.modules.items() if _under(n, finder.roots)}
    for n in saved:
        del sys.modules[n]
    sys.meta_path.insert(0, finder)
    try:
        yield finder
    finally:
        sys.meta_path.remove(finder)
        for n in [n for n in sys.modules if _under(n, finder.roots)]:
            del sys.modules[n]
        sys.modules.update(saved)
