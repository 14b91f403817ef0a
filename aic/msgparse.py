"""A small parser of ROS 2 interface definitions (.msg, .srv, .action): fields, defaults, constants.

The bridge's message stand-ins are generated from definition files at import time (`aic/definitions/`),
so their names, types, defaults and constants are the definitions' own; the same parser reads the
challenge's reference files in the parity test. Comments and blank lines are ignored; a type without a
package (`Pose`) is one of the defining package's own.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from insertkit.errors import InsertkitError

PRIMITIVES = (
    "bool",
    "byte",
    "char",
    "float32",
    "float64",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "string",
    "wstring",
)
_ARRAY = re.compile(r"^(?P<base>[^\[\]]+)(?:\[(?P<bound><=)?(?P<size>\d*)\])?$")


class DefinitionError(InsertkitError, ValueError):
    """A definition line the parser cannot read (the file and line say where)."""


@dataclass(frozen=True)
class FieldType:
    """`base` is a primitive (`float64`) or a message (`geometry_msgs/Pose`); `size` None is a scalar, -1
    an unbounded array, n > 0 a fixed array (or, with `bounded`, at most n)."""

    base: str
    size: int | None = None
    bounded: bool = False

    @property
    def is_primitive(self) -> bool:
        return self.base in PRIMITIVES or self.base.startswith(("string<=", "wstring<="))

    @property
    def is_array(self) -> bool:
        return self.size is not None

    def __str__(self) -> str:
        if self.size is None:
            return self.base
        if self.size < 0:
            return f"sequence<{self.base}>"
        return f"{self.base}[{'<=' if self.bounded else ''}{self.size}]"


@dataclass(frozen=True)
class Field:
    name: str
    type: FieldType
    default: str | None = None  # the definition's default literal, if any


@dataclass(frozen=True)
class Constant:
    name: str
    type: str
    value: str  # the literal as written


@dataclass(frozen=True)
class MessageDef:
    package: str
    name: str
    fields: tuple[Field, ...]
    constants: tuple[Constant, ...]


def _strip_comment(line: str) -> str:
    # A '#' inside a quoted string default is not a comment; the definitions used here have none.
    return line.split("#", 1)[0].strip()


def parse_type(text: str, package: str) -> FieldType:
    m = _ARRAY.match(text)
    if m is None:
        raise DefinitionError(
            f"type {text!r} is not a ROS type (e.g. float64, float64[6], geometry_msgs/Pose)"
        )
    base = m.group("base")
    if base not in PRIMITIVES and not base.startswith(("string<=", "wstring<=")) and "/" not in base:
        base = f"{package}/{base}"
    if "[" not in text:
        return FieldType(base)
    size = m.group("size")
    if not size:
        return FieldType(base, -1)
    return FieldType(base, int(size), bool(m.group("bound")))


def parse_message(text: str, package: str, name: str) -> MessageDef:
    """One message definition (or one section of a .srv / .action)."""
    fields: list[Field] = []
    constants: list[Constant] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw)
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) != 2:
            raise DefinitionError(f"{package}/{name} line {lineno}: {raw!r} is not 'TYPE NAME [DEFAULT]'")
        type_text, rest = parts
        if re.match(r"^\w+\s*=", rest):  # NAME=VALUE (spaces allowed) is a constant
            cname, value = (s.strip() for s in rest.split("=", 1))
            constants.append(Constant(cname, type_text, value))
            continue
        field_parts = rest.split(None, 1)
        default = field_parts[1].strip() if len(field_parts) == 2 else None
        fields.append(Field(field_parts[0], parse_type(type_text, package), default))
    return MessageDef(package, name, tuple(fields), tuple(constants))


def split_sections(text: str, kind: str) -> list[str]:
    """The sections of a definition: one for .msg, request/response for .srv, goal/result/feedback for
    .action (separated by lines of '---')."""
    sections = re.split(r"^\s*---\s*$", text, flags=re.MULTILINE)
    want = {"msg": 1, "srv": 2, "action": 3}[kind]
    if len(sections) != want:
        raise DefinitionError(
            f"a .{kind} definition has {want} section(s) separated by '---', got {len(sections)}"
        )
    return sections


SECTION_NAMES = {"msg": ("",), "srv": ("Request", "Response"), "action": ("Goal", "Result", "Feedback")}


def parse_definition(text: str, package: str, name: str, kind: str) -> dict[str, MessageDef]:
    """{section name: definition}: {"": msg} for a .msg, {"Request", "Response"} for a .srv and
    {"Goal", "Result", "Feedback"} for a .action."""
    out = {}
    for section, body in zip(SECTION_NAMES[kind], split_sections(text, kind), strict=True):
        out[section] = parse_message(body, package, f"{name}_{section}" if section else name)
    return out
