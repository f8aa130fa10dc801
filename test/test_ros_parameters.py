"""The node's parameter rules in-process: hints, ranges and the README."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from rclpy.parameter import Parameter

from quasirigid_sim import ParameterError
from quasirigid_sim.core import parameters as core
from quasirigid_sim.ros.parameters import (
    DECLARATION_BY_NAME,
    DECLARATIONS,
    check_type,
)

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_hint_to_send_doubles_comes_only_with_integers():
    def reason(name, param):
        with pytest.raises(ParameterError) as err:
            check_type(DECLARATION_BY_NAME[name], param)
        return str(err.value)

    assert "(send 5.0, not 5)" in reason("d", Parameter("d", value=5))
    assert "send [1.0, 2.0, 3.0], not [1, 2, 3]" in reason("d_axes", Parameter("d_axes", value=[1, 2, 3]))
    for name, value in (("d", "abc"), ("d", [0.1, 0.2, 0.3]), ("d", True), ("d_axes", [0.1, 0.2]),
                        ("d_axes", ["a", "b", "c"])):
        text = reason(name, Parameter(name, value=value))
        assert "send" not in text and f"'{name}'" in text


def test_the_declarations_take_their_ranges_from_the_core():
    assert (DECLARATION_BY_NAME["rtol"].low, DECLARATION_BY_NAME["rtol"].high) == core.RTOL_RANGE
    assert (DECLARATION_BY_NAME["atol"].low, DECLARATION_BY_NAME["atol"].high) == core.ATOL_RANGE
    assert DECLARATION_BY_NAME["sigma"].low == DECLARATION_BY_NAME["sigma_axes"].low == core.SIGMA_MIN
    low, high = (core.number_text(x) for x in core.S_NORM_RANGE)
    assert f"{low} <= |S| <= {high}" in DECLARATION_BY_NAME["angular_momentum"].description
    # every declared lower bound is one the core enforces too: the core refuses what lies below it
    for decl in DECLARATIONS:
        if decl.kind == "double" and decl.low is not None and decl.name in core.SimParameters.KEYS:
            below = decl.low - max(abs(decl.low), 1e-300) * 0.5 if decl.low else -1e-3
            with pytest.raises(ParameterError, match=f"'{decl.name}'"):
                core.SimParameters.from_mapping({decl.name: below})


def _readme_rows() -> dict[str, str]:
    """Parameter name → its row of the README's parameter table (the node section's)."""
    lines = README.read_text().splitlines()
    start = lines.index("| parameter | default | allowed | takes effect |")
    rows = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        for name in re.findall(r"`(\w+)`", line.split("|")[1]):
            rows[name] = line
    return rows


def test_readme_parameter_table_states_every_declared_range():
    rows = _readme_rows()
    for decl in DECLARATIONS:
        assert decl.name in rows, decl.name
        assert decl.bounds_text() in rows[decl.name], (decl.name, decl.bounds_text())
    low, high = (core.number_text(x) for x in core.S_NORM_RANGE)
    assert f"{low} ≤ \\|S\\| ≤ {high}" in rows["angular_momentum"]
