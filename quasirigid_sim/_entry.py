"""The console scripts (setup.py's entry points): each imports its command first, and a Ctrl-C that
arrives meanwhile ends it with the status that command gives a Ctrl-C, not a KeyboardInterrupt
traceback from the middle of an import (numpy, numba or rclpy take a few tenths of a second).

Only this module and the package's light ``__init__`` are imported before the guard is in place.
"""

from __future__ import annotations

import importlib
import sys

#: the CLI's exit status after a Ctrl-C (cli.main's, an interrupted sweep's)
INTERRUPTED = 130
#: what each command exits with on Ctrl-C: the CLI INTERRUPTED, a node 0 (its shutdown)
_CTRL_C_STATUS = {"quasirigid_sim.cli": INTERRUPTED, "quasirigid_sim.nodes.sim_node": 0,
                  "quasirigid_sim.nodes.recorder_node": 0}


def _start(module: str, function: str) -> object:
    try:
        command = getattr(importlib.import_module(module), function)
    except KeyboardInterrupt:
        sys.exit(_CTRL_C_STATUS[module])
    return command()


def quasirigid_sim() -> object:
    """``quasirigid-sim``: :func:`quasirigid_sim.cli.run`."""
    return _start("quasirigid_sim.cli", "run")


def sim_node() -> object:
    """``sim_node`` (``ros2 run quasirigid_sim sim_node``): :func:`quasirigid_sim.nodes.sim_node.main`."""
    return _start("quasirigid_sim.nodes.sim_node", "main")


def recorder_node() -> object:
    """``recorder_node``: :func:`quasirigid_sim.nodes.recorder_node.main`."""
    return _start("quasirigid_sim.nodes.recorder_node", "main")
