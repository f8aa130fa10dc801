"""Validation of parameters and property-based runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quasirigid_sim import BlowUpError, ParameterError, SimParameters, rest_moments_of_box, simulate

finite = st.floats(allow_nan=False, allow_infinity=False)


def test_defaults_are_the_sources_case_e():
    p = SimParameters()
    assert p.model == "dissipative"
    assert np.allclose(p.d, 0.1) and np.allclose(p.gamma, 0.05) and np.allclose(p.sigma, 0.1)
    assert np.allclose(p.rest_moments, [1 / 16, 1 / 4, 1])
    assert np.allclose(4 * (p.rest_moments.sum() - p.rest_moments), [5, 4.25, 1.25])


def test_box_sides_give_the_sources_rest_moments():
    # a = 1/√(4/3)... sides (a, 2a, 4a) with m = 1 and M3 = 1 → a² = 12/16
    a = math.sqrt(12 / 16)
    assert np.allclose(rest_moments_of_box([a, 2 * a, 4 * a], 1.0), [1 / 16, 1 / 4, 1])
    p = SimParameters.from_mapping({"box_sides": [a, 2 * a, 4 * a], "mass": 1.0})
    assert np.allclose(p.rest_moments, [1 / 16, 1 / 4, 1])


def test_per_axis_form_overrides_isotropic():
    p = SimParameters.from_mapping({"d": 0.1, "d_axes": [0.1, 0.2, 0.3]})
    assert np.allclose(p.d, [0.1, 0.2, 0.3])
    p = SimParameters.from_mapping({"d": 0.2, "d_axes": []})
    assert np.allclose(p.d, 0.2)


@pytest.mark.parametrize("values, name, fragment", [
    ({"d": -0.1}, "d", "≥ 0"),
    ({"gamma": float("nan")}, "gamma", "finite"),
    ({"sigma": 0.0}, "sigma", "≥ 1e-9"),
    ({"sigma": 0.99e-9}, "sigma", "≥ 1e-9"),
    ({"sigma_axes": [0.1, 0.1]}, "sigma_axes", "3 such numbers"),
    ({"d": True}, "d", "finite number"),
    ({"d": "0.1"}, "d", "finite number"),
    ({"mass": 10**400}, "mass", "finite number"),          # an int no double holds (YAML reads one)
    ({"rest_moments": [1, -1, 1]}, "rest_moments", "> 0"),
    ({"rest_moments": [1, 1]}, "rest_moments", "3 finite"),
    ({"box_sides": [1, 0, 1]}, "box_sides", "> 0"),
    ({"box_sides": [1, 1, 1], "mass": 0}, "mass", "> 0"),
    ({"angular_momentum": [0, 0, 0]}, "angular_momentum", "or S = 0 at temperature > 0"),
    ({"initial_rotvec": [0, 0, float("inf")]}, "initial_rotvec", "finite"),
    ({"model": "rigid"}, "model", "dissipative | euler"),
    ({"rtol": 1.0}, "rtol", "[1e-14, 1e-3]"),
    ({"atol": 0.0}, "atol", "[1e-20, 1e-3]"),
    ({"initial_moments": [0.1, 0.0, 1]}, "initial_moments", "> 0"),
    ({"colour": 3}, "colour", "one of"),
])
def test_invalid_values_name_the_parameter_and_range(values, name, fragment):
    with pytest.raises(ParameterError) as info:
        SimParameters.from_mapping(values)
    assert info.value.name == name
    assert f"'{name}'" in str(info.value)
    assert fragment in str(info.value)


def test_replace_validates():
    with pytest.raises(ParameterError, match="'gamma'"):
        SimParameters().replace(gamma=-1.0)


axis = st.one_of(st.floats(0, 1), st.lists(st.floats(0, 1), min_size=3, max_size=3))
positive_axis = st.one_of(st.floats(1e-3, 10), st.lists(st.floats(1e-3, 10), min_size=3, max_size=3))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(
    model=st.sampled_from(["dissipative", "euler"]),
    d=axis, gamma=axis, sigma=positive_axis,
    rest=st.lists(st.floats(0.01, 5), min_size=3, max_size=3),
    spin=st.lists(st.floats(-5, 5), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1),
    rotvec=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
)
def test_random_valid_parameters_run_finite_or_raise_the_typed_blow_up(model, d, gamma, sigma, rest, spin, rotvec):
    params = SimParameters.from_mapping({
        "model": model, "d": d, "gamma": gamma, "sigma": sigma, "rest_moments": rest,
        "angular_momentum": spin, "initial_rotvec": rotvec, "rtol": 1e-8, "atol": 1e-10,
    })
    result = simulate(params, 5.0, 0.5)
    traj = result.trajectory
    assert np.all(np.isfinite(traj.y))
    if result.blow_up is None:
        assert len(traj) == 11
        assert np.all(traj.moments > 0) or params.rigid
        total = traj.mechanical_energy + traj.dissipated_energy
        # local errors of ~rtol per step add up: stiff draws take 10⁴ steps in 5 time units
        bound = max(1e-5, 10 * result.stats.nsteps * params.rtol)
        assert abs(total[-1] - total[0]) <= bound * max(1.0, total[0])
    else:
        assert isinstance(result.blow_up, BlowUpError) and result.blow_up.reason


bad_number = st.one_of(st.floats(max_value=-1e-9), st.just(float("nan")), st.just(float("inf")))


@settings(max_examples=60, deadline=None)
@given(key=st.sampled_from(["d", "gamma", "sigma", "mass"]), value=bad_number)
def test_random_invalid_scalars_are_rejected(key, value):
    with pytest.raises(ParameterError) as info:
        SimParameters.from_mapping({key: value})
    assert info.value.name == key


@settings(max_examples=60, deadline=None)
@given(key=st.sampled_from(["d_axes", "gamma_axes", "sigma_axes", "rest_moments", "angular_momentum",
                            "initial_rotvec"]),
       value=st.lists(finite, min_size=0, max_size=6).filter(lambda v: len(v) not in (0, 3)))
def test_random_wrong_lengths_are_rejected(key, value):
    with pytest.raises(ParameterError) as info:
        SimParameters.from_mapping({key: value})
    assert info.value.name == key
