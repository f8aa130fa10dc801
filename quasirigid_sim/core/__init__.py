"""Physics core: no ROS import. State, equations, integrator, energies, analysis.

The names below are imported on first use (:mod:`._lazy`): importing a light module of the core
(parameters, config, layout) does not load numba and the compiled kernels.
"""

from __future__ import annotations

from ._lazy import lazy_names

__all__, __getattr__ = lazy_names(__name__, {
    "analysis": ("Event", "EventDetector", "EventKind", "RunSummary", "analyse", "centrifugal_equilibrium"),
    "config": ("load_config", "preset_dir", "preset_path", "read_parameter_file", "split_parameters"),
    "equations": ("initial_state", "quaternion_from_rotvec", "quaternion_to_matrix"),
    "integrator": ("BlowUpError", "Integrator", "SolverStats"),
    "parameters": ("ParameterError", "SimParameters", "rest_moments_of_box"),
    "run": ("RunResult", "sample_times", "simulate"),
    "summary": ("DetectorSettings", "TailFit", "Verdict"),
    "trajectory": ("CSV_COLUMNS", "Trajectory"),
})
