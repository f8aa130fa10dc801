"""One source of defaults: the core's parameter set; node, CLI help and README agree with it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quasirigid_sim import SimParameters
from quasirigid_sim.cli import main, make_parser
from quasirigid_sim.core.parameters import (
    ATOL_RANGE,
    PRESET_TILT,
    RTOL_RANGE,
    S_NORM_RANGE,
    SIGMA_MIN,
    number_text,
    range_text,
)
from quasirigid_sim.ros.parameters import DECLARATION_BY_NAME

# the source's case (e), written out independently of the code, with the presets' tilt (its home: PRESET_TILT)
CASE_E = {"model": "dissipative", "d": 0.1, "gamma": 0.05, "sigma": 0.1, "rest_moments": [0.0625, 0.25, 1.0],
          "mass": 1.0, "angular_momentum": [0.0, 0.0, 4.25], "initial_rotvec": [math.pi / 2, 0.0, PRESET_TILT],
          "rtol": 1e-10, "atol": 1e-12}
README = Path(__file__).resolve().parents[1] / "README.md"


def test_core_defaults_are_case_e_with_the_presets_tilt():
    core = SimParameters()
    for key, value in CASE_E.items():
        got = getattr(core, key)
        assert (got == value) if isinstance(value, str) else np.allclose(got, value), key


def test_node_declarations_take_the_core_defaults():
    for key, value in CASE_E.items():
        default = DECLARATION_BY_NAME[key].default
        assert (default == value) if isinstance(value, str) else np.allclose(default, value), key


def _run_help(capsys) -> str:
    with pytest.raises(SystemExit) as done:
        make_parser().parse_args(["run", "--help"])
    assert done.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def test_cli_help_states_the_core_defaults(capsys):
    text = _run_help(capsys)
    for fragment in ("(default dissipative)", "(default 0.1)", "(default 0.05)", "(default 0.0625 0.25 1)",
                     "(default 1)", "(default 0 0 4.25)", f"1.5708 0 {PRESET_TILT:g}", "(default 1e-10)", "(default 1e-12)"):
        assert fragment in text, fragment


def test_cli_help_and_readme_state_the_core_ranges(capsys):
    # the ranges the core enforces (core/parameters.py), as every message writes them
    rtol, atol = range_text(*RTOL_RANGE), range_text(*ATOL_RANGE)
    s_norm = f"{number_text(S_NORM_RANGE[0])} ≤ |S| ≤ {number_text(S_NORM_RANGE[1])}"
    text = _run_help(capsys)
    for fragment in (f"relative tolerance in {rtol}", f"absolute tolerance in {atol}",
                     f"Σ ≥ {number_text(SIGMA_MIN)}", s_norm):
        assert fragment in text, fragment
    readme = README.read_text().replace("\\|", "|")   # a | inside a Markdown table cell is written \|
    for fragment in (rtol, atol, f"[{number_text(SIGMA_MIN)}, ", s_norm):
        assert fragment in readme, fragment


def test_readme_parameter_table_states_the_same_defaults():
    text = README.read_text()
    assert "| `d`, `gamma`, `sigma` | 0.1, 0.05, 0.1 |" in text
    assert f"| `initial_rotvec` | [π/2, 0, {PRESET_TILT:g}] |" in text
    assert "| `angular_momentum` | [0, 0, 4.25] |" in text


@pytest.mark.slow
def test_cli_without_a_preset_runs_what_the_node_runs_and_the_exact_flag_changes_it(capsys):
    assert main(["run", "--t-end", "80", "--no-progress"]) == 0
    assert "verdict: relaxed" in capsys.readouterr().out        # as sim_node's default (case (e))
    assert main(["run", "--t-end", "30", "--no-progress", "--exact-initial-state"]) == 0
    assert "verdict: intermediate" in capsys.readouterr().out   # the unstable equilibrium, untouched


def test_node_only_keys_of_parameter_files_match_the_node_declarations():
    from quasirigid_sim.core.config import NODE_KEYS
    from quasirigid_sim.nodes.sim_node import RUNTIME_MODEL_KEYS
    from quasirigid_sim.ros.parameters import DECLARATIONS, RUNTIME

    declared = {d.name for d in DECLARATIONS}
    assert set(NODE_KEYS) == (declared - set(SimParameters.KEYS)) | {"use_sim_time"}
    assert declared - set(NODE_KEYS) <= set(SimParameters.KEYS)
    # what Integrator.set_parameters takes: d, γ, Σ (and their per-axis forms) and T
    assert RUNTIME_MODEL_KEYS == {"d", "gamma", "sigma", "d_axes", "gamma_axes", "sigma_axes", "temperature"}
    assert all(DECLARATION_BY_NAME[k].applies == RUNTIME for k in RUNTIME_MODEL_KEYS)
