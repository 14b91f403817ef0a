"""Message, service and action classes generated from the definition files (`aic/definitions/`).

Each class behaves like an rclpy-generated one where a policy can tell: keyword construction with the
definition's defaults (an unknown keyword is an error), the definition's constants as class attributes,
type-checked assignment (a float64 field takes a Python float, not an int, as rclpy asserts), fixed-size
numeric arrays as numpy arrays of their length, unbounded ones as `array.array`, nested messages,
`get_fields_and_field_types()`, equality and an rclpy-style repr. A service has `.Request` and
`.Response`, an action `.Goal`, `.Result` and `.Feedback`.
"""

from __future__ import annotations

import array
import ast
import types
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from insertkit.aic.msgparse import SECTION_NAMES, FieldType, MessageDef, parse_definition
from insertkit.errors import InsertkitError

KINDS = ("msg", "srv", "action")
_INT_RANGES = {
    "byte": (0, 255),
    "char": (0, 255),
    "int8": (-(2**7), 2**7 - 1),
    "uint8": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint64": (0, 2**64 - 1),
}
_TYPECODES = {
    "float32": "f",
    "float64": "d",
    "int8": "b",
    "uint8": "B",
    "byte": "B",
    "char": "B",
    "int16": "h",
    "uint16": "H",
    "int32": "i",
    "uint32": "I",
    "int64": "q",
    "uint64": "Q",
}
_NUMPY_DTYPES: dict[str, Any] = {
    "float32": np.float32,
    "float64": np.float64,
    **{k: np.dtype(v) for k, v in _TYPECODES.items()},
}


class UnknownInterfaceError(InsertkitError, LookupError):
    """A type the definitions do not hold."""


def _is_float(base: str) -> bool:
    return base in ("float32", "float64")


def _is_string(base: str) -> bool:
    return base in ("string", "wstring") or base.startswith(("string<=", "wstring<="))


def _check_scalar(cls_name: str, name: str, base: str, value: Any) -> Any:
    """rclpy's setter assertions for a primitive scalar."""
    if _is_float(base):
        if not isinstance(value, float):
            raise AssertionError(f"The '{name}' field of {cls_name} must be of type 'float'")
        return value
    if base == "bool":
        if not isinstance(value, bool):
            raise AssertionError(f"The '{name}' field of {cls_name} must be of type 'bool'")
        return value
    if _is_string(base):
        if not isinstance(value, str):
            raise AssertionError(f"The '{name}' field of {cls_name} must be of type 'str'")
        return value
    lo, hi = _INT_RANGES[base]
    if not isinstance(value, int) or not lo <= value <= hi:
        raise AssertionError(
            f"The '{name}' field of {cls_name} must be an integer in [{lo}, {hi}], got {value!r}"
        )
    return value


def _check_array(cls_name: str, name: str, ftype: FieldType, value: Any, resolve: Any) -> Any:
    size, base = ftype.size, ftype.base
    if isinstance(value, str) or not hasattr(value, "__len__"):
        raise AssertionError(f"The '{name}' field of {cls_name} must be a sequence of {base}")
    n = len(value)
    if size is not None and size > 0 and ((ftype.bounded and n > size) or (not ftype.bounded and n != size)):
        raise AssertionError(
            f"The '{name}' field of {cls_name} must have {'at most ' if ftype.bounded else ''}{size} "
            f"elements, got {n}"
        )
    if not ftype.is_primitive:
        cls = resolve(base)
        if not all(isinstance(v, cls) for v in value):
            raise AssertionError(f"The '{name}' field of {cls_name} must hold {base} messages")
        return list(value)
    if _is_string(base) or base == "bool":
        return [_check_scalar(cls_name, name, base, v) for v in value]
    if isinstance(value, bytes | bytearray | memoryview):
        if base not in ("uint8", "byte", "char"):
            raise AssertionError(f"The '{name}' field of {cls_name} takes bytes only as uint8[]")
        return array.array(_TYPECODES[base], bytes(value))
    arr = np.asarray(value)
    if arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool or n == 0):
        raise AssertionError(f"The '{name}' field of {cls_name} must be a flat sequence of {base}")
    if size is not None and size > 0 and not ftype.bounded:
        return arr.astype(_NUMPY_DTYPES[base], copy=True)
    return array.array(_TYPECODES[base], arr.astype(_NUMPY_DTYPES[base], copy=False).tobytes())


def _literal(ftype: FieldType, text: str) -> Any:
    """A definition's default or constant literal as the field's Python value."""
    value = ast.literal_eval(text) if not _is_string(ftype.base) or text[:1] in "\"'" else text
    if ftype.base == "bool" and isinstance(value, str):
        value = value.lower() == "true"
    if _is_float(ftype.base):
        return [float(v) for v in value] if isinstance(value, list) else float(value)
    return value


@dataclass
class InterfaceRegistry:
    """Classes of every definition under `aic/definitions/` (by `package/Name`), built on first use, so
    a run's bridge and the policy it loads share the same classes."""

    _defs: dict[tuple[str, str], tuple[str, dict[str, MessageDef]]] = field(default_factory=dict)
    _classes: dict[str, type] = field(default_factory=dict)
    _modules: dict[str, types.ModuleType] = field(default_factory=dict)

    def __post_init__(self) -> None:
        root = resources.files("insertkit.aic") / "definitions"
        for pkg_dir in root.iterdir():
            if not pkg_dir.is_dir():
                continue
            for kind_dir in pkg_dir.iterdir():
                if not kind_dir.is_dir() or kind_dir.name not in KINDS:
                    continue
                for f in kind_dir.iterdir():
                    stem, _, ext = f.name.partition(".")
                    if ext != kind_dir.name:
                        continue
                    text = f.read_text()
                    sections = parse_definition(text, pkg_dir.name, stem, kind_dir.name)
                    self._defs[(pkg_dir.name, stem)] = (kind_dir.name, sections)

    # --- lookup -----------------------------------------------------------------------------------
    def packages(self) -> dict[str, tuple[str, ...]]:
        """{package: its interface kinds}, e.g. {"geometry_msgs": ("msg",), ...}."""
        out: dict[str, set[str]] = {}
        for (pkg, _), (kind, _) in self._defs.items():
            out.setdefault(pkg, set()).add(kind)
        return {p: tuple(sorted(k)) for p, k in sorted(out.items())}

    def definition(self, package: str, name: str) -> tuple[str, dict[str, MessageDef]]:
        try:
            return self._defs[(package, name)]
        except KeyError:
            raise UnknownInterfaceError(
                f"no interface {package}/{name}; the bridge has {sorted(f'{p}/{n}' for p, n in self._defs)}"
            ) from None

    def message(self, type_name: str) -> type:
        """The class of `package/Name` (a message) or `package/Name_Request` style section."""
        if type_name in self._classes:
            return self._classes[type_name]
        package, _, name = type_name.partition("/")
        kind, sections = self.definition(package, name)
        if kind != "msg":
            raise UnknownInterfaceError(f"{type_name} is a {kind}, not a message")
        cls = self._build(sections[""], f"{package}.msg")
        self._classes[type_name] = cls
        return cls

    def module(self, package: str, kind: str) -> types.ModuleType:
        """The `package.kind` module (e.g. `geometry_msgs.msg`) with every class of that kind."""
        key = f"{package}.{kind}"
        if key in self._modules:
            return self._modules[key]
        names = sorted(n for (p, n), (k, _) in self._defs.items() if p == package and k == kind)
        if not names:
            raise UnknownInterfaceError(f"no module {key}; the bridge has {self.module_names()}")
        mod = types.ModuleType(key, f"insertkit stand-in for {key} (generated from its definitions)")
        for name in names:
            setattr(
                mod,
                name,
                self.message(f"{package}/{name}") if kind == "msg" else self._compound(package, name),
            )
        mod.__all__ = names  # type: ignore[attr-defined]  # a fresh ModuleType: __all__ is set here
        self._modules[key] = mod
        return mod

    def module_names(self) -> list[str]:
        return sorted({f"{p}.{k}" for (p, _), (k, _) in self._defs.items()})

    # --- class building ---------------------------------------------------------------------------
    def _compound(self, package: str, name: str) -> type:
        kind, sections = self._defs[(package, name)]
        members = {s: self._build(sections[s], f"{package}.{kind}") for s in SECTION_NAMES[kind]}
        return type(name, (), {**members, "__module__": f"{package}.{kind}", "__doc__": f"{package}/{name}"})

    def _build(self, d: MessageDef, module: str) -> type:
        registry = self
        fields = d.fields
        cls_name = d.name
        slot_names = tuple(f"_{f.name}" for f in fields)

        def default_of(f: Any) -> Any:
            t = f.type
            if f.default is not None:
                value = _literal(t, f.default)
                return _check_array(cls_name, f.name, t, value, registry.message) if t.is_array else value
            if t.is_array:
                if t.is_primitive and t.size and t.size > 0 and not t.bounded and not _is_string(t.base):
                    return np.zeros(t.size, dtype=_NUMPY_DTYPES.get(t.base, np.float64))
                if t.is_primitive and not _is_string(t.base) and t.base != "bool":
                    return array.array(_TYPECODES[t.base])
                return []
            if not t.is_primitive:
                return registry.message(t.base)()
            if _is_float(t.base):
                return 0.0
            if t.base == "bool":
                return False
            if _is_string(t.base):
                return ""
            return 0

        def init(self: Any, **kwargs: Any) -> None:
            unknown = sorted(set(kwargs) - {f.name for f in fields})
            if unknown:
                raise AssertionError(
                    f"Invalid arguments passed to constructor of {cls_name}: {', '.join(unknown)}; "
                    f"fields: {', '.join(f.name for f in fields) or 'none'}"
                )
            for f in fields:
                setattr(self, f.name, kwargs[f.name] if f.name in kwargs else default_of(f))

        def make_property(f: Any) -> property:
            slot, t = f"_{f.name}", f.type

            def get(self: Any) -> Any:
                return getattr(self, slot)

            def set_(self: Any, value: Any) -> None:
                if t.is_array:
                    value = _check_array(cls_name, f.name, t, value, registry.message)
                elif t.is_primitive:
                    value = _check_scalar(cls_name, f.name, t.base, value)
                elif not isinstance(value, registry.message(t.base)):
                    raise AssertionError(f"The '{f.name}' field of {cls_name} must be a {t.base}")
                object.__setattr__(self, slot, value)

            return property(get, set_)

        def equal(self: Any, other: object) -> bool:
            if type(other) is not type(self):
                return NotImplemented
            for f in fields:
                a, b = getattr(self, f.name), getattr(other, f.name)
                if isinstance(a, np.ndarray | array.array) or isinstance(b, np.ndarray | array.array):
                    if not np.array_equal(np.asarray(a), np.asarray(b)):
                        return False
                elif a != b:
                    return False
            return True

        def describe(self: Any) -> str:
            body = ", ".join(f"{f.name}={_short(getattr(self, f.name))}" for f in fields)
            return f"{module}.{cls_name}({body})"

        def get_fields_and_field_types(cls: Any) -> dict[str, str]:
            return {f.name: str(f.type) for f in fields}

        namespace: dict[str, Any] = {
            "__slots__": slot_names,
            "__module__": module,
            "__doc__": f"{module.split('.')[0]}/{cls_name} (generated from its definition)",
            "__init__": init,
            "__eq__": equal,
            "__hash__": None,
            "__repr__": describe,
            "get_fields_and_field_types": classmethod(get_fields_and_field_types),
        }
        for f in fields:
            namespace[f.name] = make_property(f)
        for c in d.constants:
            namespace[c.name] = _literal(FieldType(c.type), c.value)
        return type(cls_name, (), namespace)


def _short(value: Any) -> str:
    """A repr that does not print a whole image."""
    if (
        isinstance(value, np.ndarray | array.array | Sequence)
        and not isinstance(value, str)
        and len(value) > 12
    ):
        return f"<{len(value)} values>"
    if isinstance(value, np.ndarray):
        return f"array({value.tolist()})"
    return repr(value)
