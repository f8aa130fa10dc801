"""Physics core: no ROS import. State, equations, integrator, energies, analysis."""

from .analysis import (
    Event,
    EventDetector,
    EventKind,
    RunSummary,
    analyse,
    centrifugal_equilibrium,
)
from .config import load_config, preset_dir, preset_path, read_parameter_file, split_parameters
from .equations import initial_state, quaternion_from_rotvec, quaternion_to_matrix
from .integrator import BlowUpError, Integrator, SolverStats
from .parameters import ParameterError, SimParameters, rest_moments_of_box
from .run import RunResult, sample_times, simulate
from .summary import DetectorSettings, TailFit, Verdict
from .trajectory import CSV_COLUMNS, Trajectory

__all__ = [
    "BlowUpError", "CSV_COLUMNS", "DetectorSettings", "Event", "EventDetector", "EventKind", "Integrator",
    "ParameterError", "RunResult", "RunSummary", "SimParameters", "SolverStats", "Trajectory",
    "analyse", "centrifugal_equilibrium", "initial_state", "load_config", "preset_dir",
    "preset_path", "quaternion_from_rotvec", "quaternion_to_matrix", "read_parameter_file",
    "rest_moments_of_box", "sample_times", "simulate", "split_parameters", "TailFit", "Verdict",
]
