"""ros2msg schema text of a message type, built as rosbag2 builds it.

The root ``.msg`` text, then for every dependency not yet included (depth
first, in order of appearance): a newline, 80 ``=``, ``MSG: pkg/Type`` and
that type's text. The ``.msg`` files are the installed ones, found under
``<prefix>/share/<pkg>/msg/`` of each prefix in AMENT_PREFIX_PATH and of this
Python.
"""

from __future__ import annotations

import functools
import os
import re
import sys
from pathlib import Path

SEPARATOR = "=" * 80
PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring", "time", "duration",
}


def _prefixes() -> list[Path]:
    out = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    out.append(Path(sys.prefix))
    return out


@functools.cache
def msg_text(type_name: str) -> str:
    """Text of the installed .msg file of ``pkg/Type`` or ``pkg/msg/Type``."""
    pkg, name = _split(type_name)
    for prefix in _prefixes():
        path = prefix / "share" / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    raise FileNotFoundError(f"no {pkg}/msg/{name}.msg under " + ", ".join(map(str, _prefixes())))


def _split(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f"not a message type name: {type_name!r}")


def dependencies(pkg: str, text: str) -> list[str]:
    """Message types (``pkg/Type``) used by the fields of a .msg text, in order."""
    out: list[str] = []
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in tokens[1] or "=" in tokens[0]:
            continue  # blank, comment or constant
        base = re.sub(r"(<=\d+)?(\[[^\]]*\])?$", "", tokens[0])
        if base in PRIMITIVES:
            continue
        full = "std_msgs/Header" if base == "Header" else (base if "/" in base else f"{pkg}/{base}")
        if full not in out:
            out.append(full)
    return out


@functools.cache
def schema_text(type_name: str) -> str:
    """The concatenated ros2msg schema of ``pkg/msg/Type`` (rosbag2's rule)."""
    pkg, name = _split(type_name)
    root = msg_text(f"{pkg}/{name}")
    parts = [root]
    seen = {f"{pkg}/{name}"}

    def visit(dep_pkg: str, text: str) -> None:
        for dep in dependencies(dep_pkg, text):
            if dep in seen:
                continue
            seen.add(dep)
            dep_text = msg_text(dep)
            parts.append(f"\n{SEPARATOR}\nMSG: {dep}\n{dep_text}")
            visit(dep.split("/")[0], dep_text)

    visit(pkg, root)
    return "".join(parts)
