"""Physics core: no ROS import. State, equations, integrator, energies, analysis.

The names below are imported on first use (PEP 562): importing a light module of the core
(parameters, config, layout) does not load numba and the compiled kernels, so the CLI starts fast.
"""

from __future__ import annotations

import importlib
from typing import Any

#: each public name and the module of the core that is its home
_HOMES = {
    "analysis": ("Event", "EventDetector", "EventKind", "RunSummary", "analyse", "centrifugal_equilibrium"),
    "config": ("load_config", "preset_dir", "preset_path", "read_parameter_file", "split_parameters"),
    "equations": ("initial_state", "quaternion_from_rotvec", "quaternion_to_matrix"),
    "integrator": ("BlowUpError", "Integrator", "SolverStats"),
    "parameters": ("ParameterError", "SimParameters", "rest_moments_of_box"),
    "run": ("RunResult", "sample_times", "simulate"),
    "summary": ("DetectorSettings", "TailFit", "Verdict"),
    "trajectory": ("CSV_COLUMNS", "Trajectory"),
}
_MODULE_OF = {name: module for module, names in _HOMES.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
