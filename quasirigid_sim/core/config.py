"""Parameter files in the ROS 2 format (``/**: ros__parameters: {...}``).

The same presets load into the CLI and into ``sim_node`` (``--params-file``).
Keys that only the node uses are accepted here and returned apart.
"""

from __future__ import annotations

import os
import re
import stat
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from .parameters import ParameterError, SimParameters

#: parameters of the ROS node that are not part of the model
NODE_KEYS = ("publish_rate", "real_time_factor", "record_mcap", "rerun", "overwrite", "frame_id", "use_sim_time")
#: keys a preset may carry for offline runs
RUN_KEYS = ("t_end", "dt_out")


class RosYamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader with ROS's number rules: ``1e-3`` is a float (YAML 1.1 says string)."""


RosYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str):
    """Parse YAML text by the rules ROS 2 parameter files follow."""
    return yaml.load(text, Loader=RosYamlLoader)


class ConfigError(ParameterError):
    """A parameter file cannot be read or has the wrong shape."""


#: largest YAML file read (parameter files and sweep specs are a few kB; a spec listing 10⁵ values ~1 MB)
MAX_YAML_BYTES = 16 << 20
#: deepest nesting of mappings and lists accepted (parameter files and specs need 4)
MAX_YAML_DEPTH = 32


def _check_nodes(root: yaml.Node | None) -> str | None:
    """What is wrong with a composed document (a duplicate key, too deep), or None.

    Each node is visited once, so alias bombs cost their size in nodes, not their expansion.
    """
    seen: set[int] = set()
    stack: list[tuple[yaml.Node, str, int]] = [(root, "", 0)] if root is not None else []
    while stack:
        node, where, depth = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if depth > MAX_YAML_DEPTH:
            return f"at most {MAX_YAML_DEPTH} levels of nesting (line {node.start_mark.line + 1})"
        if isinstance(node, yaml.MappingNode):
            lines: dict[str, int] = {}
            for key, value in node.value:
                name = str(key.value) if isinstance(key, yaml.ScalarNode) else "?"
                path = f"{where}.{name}" if where else name
                if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                    if name in lines:
                        return (f"each key once: '{path}' twice (line {lines[name]} and line "
                                f"{key.start_mark.line + 1})")
                    lines[name] = key.start_mark.line + 1
                stack.append((value, path, depth + 1))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((item, f"{where}[{k}]", depth + 1) for k, item in enumerate(node.value))
    return None


def read_yaml(path: str | Path, name: str = "config") -> Any:
    """The YAML document of a file, by ROS's number rules (parameter files and sweep specs).

    A file that cannot be read, is not a regular file of at most MAX_YAML_BYTES,
    is not UTF-8, is not valid YAML, repeats a key of a mapping or nests deeper than
    MAX_YAML_DEPTH raises :class:`ConfigError` naming ``name``, the path and what
    was wrong (with the line).
    """
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):   # /dev/zero, a FIFO: never read them whole
            raise ConfigError(name, str(path), "a regular YAML file (not a device, pipe or directory)")
        with open(path, "rb") as fh:
            data = fh.read(MAX_YAML_BYTES + 1)
        text = data.decode("utf-8")
    except OSError as err:
        raise ConfigError(name, str(path), f"a readable YAML file ({err.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(name, str(path), "a UTF-8 text file") from None
    if len(data) > MAX_YAML_BYTES:
        raise ConfigError(name, str(path), f"a YAML file of at most {MAX_YAML_BYTES >> 20} MiB")
    loader = RosYamlLoader(text)
    try:
        node = loader.get_single_node()
        problem = _check_nodes(node)
        if problem:
            raise ConfigError(name, str(path), f"valid YAML with {problem}")
        return loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = getattr(err, "problem", None) or "syntax error"
        raise ConfigError(name, str(path), f"valid YAML: {problem}{where}") from None
    except RecursionError:   # the parser recurses once per level: 5000 nested lists
        raise ConfigError(name, str(path), f"valid YAML with at most {MAX_YAML_DEPTH} levels of nesting") from None
    finally:
        loader.dispose()


def read_parameter_file(path: str | Path) -> dict[str, Any]:
    """Flat ``ros__parameters`` mapping of the first node entry of a file."""
    doc = read_yaml(path)
    shape = "a mapping '<node or /**>: {ros__parameters: {...}}'"
    if not isinstance(doc, Mapping) or not doc:
        raise ConfigError("config", str(path), shape)
    entry = next(iter(doc.values()))
    if not isinstance(entry, Mapping) or "ros__parameters" not in entry:
        raise ConfigError("config", str(path), shape)
    values = entry["ros__parameters"]
    if not isinstance(values, Mapping):
        raise ConfigError("config", str(path), shape)
    return dict(values)


def split_parameters(values: Mapping[str, Any]) -> tuple[SimParameters, dict[str, Any], dict[str, Any]]:
    """Model parameters (validated), node-only keys, run keys.

    Unknown keys raise :class:`ParameterError` naming the key.
    """
    node = {k: v for k, v in values.items() if k in NODE_KEYS}
    run = {k: v for k, v in values.items() if k in RUN_KEYS}
    model = {k: v for k, v in values.items() if k not in NODE_KEYS and k not in RUN_KEYS}
    unknown = sorted(set(model) - set(SimParameters.KEYS))
    if unknown:
        allowed = ", ".join(SimParameters.KEYS + NODE_KEYS + RUN_KEYS)
        raise ParameterError(unknown[0], model[unknown[0]], "a known key: " + allowed)
    return SimParameters.from_mapping(model), node, run


def load_config(path: str | Path) -> tuple[SimParameters, dict[str, Any], dict[str, Any]]:
    """Read and validate a parameter file: (model parameters, node keys, run keys)."""
    return split_parameters(read_parameter_file(path))


def preset_dir() -> Path:
    """Folder of the shipped presets (the source's five cases).

    The source tree's ``config/`` (editable installs, colcon ``--symlink-install``),
    else ``<prefix>/share/quasirigid_sim/config`` of this Python or of an
    ament prefix.
    """
    candidates = [Path(__file__).resolve().parents[2] / "config",
                  Path(sys.prefix) / "share" / "quasirigid_sim" / "config"]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / "quasirigid_sim" / "config")
    for candidate in candidates:
        if (candidate / "case_e.yaml").is_file():
            return candidate
    raise FileNotFoundError("preset folder not found: " + ", ".join(map(str, candidates)))


def preset_path(name: str) -> Path:
    """Path of a shipped preset by name (``case_a`` … ``case_e``) or a file path."""
    path = Path(name)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    found = preset_dir() / f"{name}.yaml"
    if not found.is_file():
        names = sorted(p.stem for p in preset_dir().glob("*.yaml"))
        raise ConfigError("preset", name, "one of " + ", ".join(names))
    return found
