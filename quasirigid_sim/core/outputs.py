"""Output paths: checked before any work starts, never overwritten unless asked.

Every writer (CSV, MCAP from the CLI or a node, rerun ``save:``, recorder_node)
checks its path here first and then opens it with :func:`open_output`, which
creates the file exclusively unless ``overwrite`` is set, so an existing
recording survives both a refused start and a race.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

from .parameters import ParameterError


def check_output(name: str, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """``path`` as a Path if a new file can be written there, else ParameterError naming ``name``."""
    p = Path(path)
    if not str(path):
        raise ParameterError(name, str(path), "a file path")
    if p.is_dir():
        raise ParameterError(name, str(path), "a file path, not a directory")
    if p.exists() and not overwrite:
        raise ParameterError(name, str(path), "a path that does not exist yet (or ask to overwrite: "
                             "--overwrite, or the parameter overwrite:=true)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ParameterError(name, str(path), f"a path in an existing directory ({parent} is not one)")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ParameterError(name, str(path), "a writable path")
    return p


def open_output(name: str, path: str | os.PathLike, overwrite: bool = False) -> BinaryIO:
    """Open a checked output for writing: exclusively (``xb``) unless ``overwrite``."""
    p = check_output(name, path, overwrite)
    try:
        return open(p, "wb" if overwrite else "xb")
    except FileExistsError:
        raise ParameterError(name, str(path), "a path that does not exist yet (it appeared meanwhile)") from None
    except OSError as err:
        raise ParameterError(name, str(path), f"a writable path ({err.strerror})") from None
