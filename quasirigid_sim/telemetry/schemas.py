"""ros2msg schema text of a message type, built as rosbag2 (jazzy) builds it.

rosbag2's ``LocalMessageDefinitionSource::get_full_text``: the root ``.msg``
text, then depth first, each definition's dependencies taken as a sorted set
(field types matched by its regex; a name without ``/`` is in the same
package), each type once over the whole schema: a newline, 80 ``=``,
``MSG: pkg/Type``, a newline and that type's text followed by its own
dependencies. The ``.msg`` files are the installed ones, found under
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
#: rosbag2's field-type pattern ("foo_msgs/Bar" in "foo_msgs/Bar[] bar") and its primitive names
FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                        "int32", "uint32", "int64", "uint64", "string"})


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
    """Message types (``pkg/Type``) used by the fields of a .msg text, sorted (rosbag2's set)."""
    found = set()
    for match in FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name not in PRIMITIVES:
            found.add(name if "/" in name else f"{pkg}/{name}")
    return sorted(found)


@functools.cache
def schema_text(type_name: str) -> str:
    """The concatenated ros2msg schema of ``pkg/msg/Type`` (rosbag2's rule, see the module docstring)."""
    pkg, name = _split(type_name)
    seen: set[str] = set()

    def full_text(type_: str) -> str:
        text = msg_text(type_)
        out = text
        for dep in dependencies(type_.split("/")[0], text):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{SEPARATOR}\nMSG: {dep}\n" + full_text(dep)
        return out

    return full_text(f"{pkg}/{name}")
