"""The thermal model's entry points: parameters, single runs, the batch, the incremental path, the
summaries under noise and the CLI (issue 14; docs/physics.md, "Thermal fluctuations")."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from thermal_theory import inertia

from quasirigid_sim import BlowUpError, Integrator, ParameterError, SimParameters, simulate
from quasirigid_sim.cli import main as cli_main
from quasirigid_sim.core import sde, thermal
from quasirigid_sim.core.analysis import centrifugal_equilibrium
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.equations import initial_state, pack_parameters
from quasirigid_sim.core.layout import N_THERMAL_STATE, P_MOMENT_LIMIT, SUMMARY
from quasirigid_sim.core.relaxed_state import STEP_PER_RATE_DEFAULT, STEP_PER_RATE_LIMIT
from quasirigid_sim.core.summary import DetectorSettings, Verdict
from quasirigid_sim.core.trajectory import ADIABATIC_CSV_COLUMNS, CSV_COLUMNS

BIN = Path(sys.executable).parent
RELAXED_ROTVEC = [0.0, -math.pi / 2, 0.0]
ISO = dict(temperature=0.01, sde_dt=0.05)
ADIABATIC = dict(thermal="adiabatic", heat_capacity=20.0, temperature=0.005, sde_dt=0.05)


def _field(rows: np.ndarray, name: str) -> np.ndarray:
    return rows[..., SUMMARY.offset(name)]


# --- parameters -------------------------------------------------------------------------------

@pytest.mark.parametrize("values, name, fragment", [
    ({"temperature": -0.1}, "temperature", "≥ 0"),
    ({"temperature": float("nan")}, "temperature", "finite"),
    ({"temperature": float("inf")}, "temperature", "finite"),
    ({"temperature": "0.1"}, "temperature", "finite number"),
    ({"thermal": "bath"}, "thermal", "isothermal | adiabatic"),
    ({"thermal": "adiabatic", "temperature": 0.1}, "heat_capacity", "required with thermal = adiabatic"),
    ({"thermal": "adiabatic", "heat_capacity": 0.0}, "heat_capacity", "> 0"),
    ({"thermal": "adiabatic", "heat_capacity": -2.0}, "heat_capacity", "> 0"),
    ({"thermal": "adiabatic", "heat_capacity": 1e300, "temperature": 1e10}, "heat_capacity", "C·temperature finite"),
    ({"seed": 1.5}, "seed", "an integer in [0, 2^64)"),
    ({"seed": 3.0}, "seed", "an integer"),
    ({"seed": True}, "seed", "an integer"),
    ({"seed": "3"}, "seed", "an integer"),
    ({"seed": -1}, "seed", "[0, 2^64)"),
    ({"seed": 2**64}, "seed", "[0, 2^64)"),
    ({"sde_dt": 0.0}, "sde_dt", "> 0"),
    ({"sde_dt": float("nan")}, "sde_dt", "finite"),
    ({"temperature": 0.01, "sde_dt": 0.2}, "sde_dt", "h·|λ| ≤ 0.5"),
    ({"temperature": 0.01, "sigma": 0.01, "sde_dt": 0.05}, "sde_dt", "fastest mode has |λ| = 10."),   # stiff: √(M₃/Σ) ≈ 10
    ({"angular_momentum": [0, 0, 0]}, "angular_momentum", "S = 0 at temperature > 0"),
    ({"angular_momentum": [0, 0, 0], "temperature": 0.1, "d": 0.0, "gamma": 0.0}, "angular_momentum", "S = 0"),
])
def test_thermal_parameters_are_refused_naming_what_is_allowed(values, name, fragment):
    with pytest.raises(ParameterError) as err:
        SimParameters.from_mapping(values)
    assert err.value.name == name and fragment in str(err.value), str(err.value)


def test_the_step_bound_comes_from_the_drifts_fastest_mode():
    params = SimParameters(temperature=0.01)
    fastest, well = params.drift_scales
    assert fastest == pytest.approx(3.571, abs=1e-3)             # the presets' shape mode along e₃
    assert params.sde_step == pytest.approx(STEP_PER_RATE_DEFAULT / fastest) == pytest.approx(0.0504, abs=1e-4)
    limit = STEP_PER_RATE_LIMIT / fastest
    SimParameters(temperature=0.01, sde_dt=0.999 * limit)
    with pytest.raises(ParameterError, match=f"{limit:.3g}"):
        SimParameters(temperature=0.01, sde_dt=1.001 * limit)
    # at T = 0 the step is unused and unchecked; adiabatic: the drift's d, γ × κ = 1 + 1/(2C) raise |λ|
    SimParameters(sde_dt=10.0)
    assert SimParameters(thermal="adiabatic", heat_capacity=0.05).drift_scales[0] > 2 * fastest
    # the curvature of the e₁ well: |S|² (1/I₂ − 1/I₁) at the relaxed shape
    moments, _ = centrifugal_equilibrium(params)
    i = inertia(moments)
    assert well == pytest.approx(4.25**2 * (1 / i[1] - 1 / i[0]), rel=1e-12)


def test_thermal_parameters_round_trip_through_the_mapping():
    params = SimParameters(**ADIABATIC, seed=2**63 + 5)
    again = SimParameters.from_mapping(params.as_mapping())
    assert again.as_mapping() == params.as_mapping() and again.seed == 2**63 + 5
    assert SimParameters.from_mapping({"heat_capacity": None, "sde_dt": None}).sde_dt is None


# --- same path wherever it runs ------------------------------------------------------------------

@pytest.mark.parametrize("values", [ISO, ADIABATIC, dict(ISO, angular_momentum=[0, 0, 0])])
def test_simulate_and_the_batch_give_the_same_summary_bit_for_bit(values):
    params = [SimParameters(**values, seed=7, initial_rotvec=[math.pi / 2, 0.0, tilt]) for tilt in (0.01, 0.2, 1.0)]
    rows = run_batch(Bodies.from_parameters(params, streams=[5, 9, 11]), 60.0, 0.05)
    for p, stream, row in zip(params, (5, 9, 11), rows, strict=True):
        result = simulate(p, 60.0, 0.05, stream=(stream, 0))
        summary = result.summary()
        assert np.array_equal(row, summary.row, equal_nan=True)
        assert row[SUMMARY.offset("flips")] == len(summary.flip_times)   # the Python detector agrees
        assert row[SUMMARY.offset("steps")] == result.stats.nsteps and row[SUMMARY.offset("evaluations")] == result.stats.nfev
        assert row[SUMMARY.offset("temperature_final")] == result.trajectory.temperature[-1]


def test_a_path_depends_on_seed_stream_and_replica_not_on_workers_or_order():
    params = [SimParameters(**ISO, seed=s) for s in (1, 1, 1, 2)] + [SimParameters(), SimParameters(**ADIABATIC)]
    streams, replicas = [0, 1, 0, 0, 4, 5], [0, 0, 1, 0, 0, 0]
    one = run_batch(Bodies.from_parameters(params, streams, replicas), 40.0, 0.05, workers=1)
    order = np.arange(len(params))[::-1]
    two = run_batch(Bodies.from_parameters([params[k] for k in order], [streams[k] for k in order],
                                           [replicas[k] for k in order]), 40.0, 0.05, workers=2)[::-1]
    assert np.array_equal(one, two, equal_nan=True)
    # split into two batches (two chunks of a sweep) with the same stream ids: the same rows
    first = run_batch(Bodies.from_parameters(params[:3], streams[:3], replicas[:3]), 40.0, 0.05)
    assert np.array_equal(first, one[:3], equal_nan=True)
    # another stream, replica or seed is another path
    k_rot = _field(one, "K_rot")
    assert len({k_rot[0], k_rot[1], k_rot[2], k_rot[3]}) == 4
    assert _field(one, "drift_fallbacks")[4] == 0 and _field(one, "temperature_final")[4] == 0   # T = 0: DOP853


# --- the incremental path (the node) --------------------------------------------------------------

def test_integrator_ticks_land_exactly_and_a_sampled_advance_is_simulate():
    params = SimParameters(**ISO, seed=4)
    integ = Integrator(params)
    spans = [0.013 * (1 + tick % 4) for tick in range(50)]
    for span in spans:
        target = integ.t + span
        integ.advance(target)
        assert integ.t == target
    # equal steps of at most sde_dt per tick: one for a tick of 0.013, 0.026 or 0.039, two for 0.052
    assert integ.stats.nsteps == sum(math.ceil(span / 0.05) for span in spans)
    times = np.arange(0.0, 20.0 + 1e-9, 0.05)
    fresh = Integrator(params)
    states = fresh.advance(20.0, np.minimum(times, 20.0))
    assert np.array_equal(states, simulate(params, 20.0, 0.05).trajectory.y)


def test_temperature_takes_effect_at_once_and_the_seed_at_reset():
    cold = SimParameters()
    a, b = Integrator(cold), Integrator(cold)
    for integ in (a, b):
        integ.advance(5.0)
    assert np.array_equal(a.y, b.y) and a.temperature == 0.0
    a.set_parameters(cold.replace(temperature=0.01, seed=1))
    b.set_parameters(cold.replace(temperature=0.01, seed=2))
    assert a.temperature == 0.01 and a.params.seed == 0        # the seed waits for the reset
    a.advance(6.0)
    b.advance(6.0)
    assert np.array_equal(a.y, b.y)                           # same seed (0) until reset: the same numbers
    c = Integrator(cold.replace(temperature=0.01, seed=1))
    d = Integrator(cold.replace(temperature=0.01, seed=1))
    e = Integrator(cold.replace(temperature=0.01, seed=2))
    for integ in (c, d, e):
        integ.advance(3.0)
    assert np.array_equal(c.y, d.y) and not np.array_equal(c.y, e.y)
    c.reset()
    c.advance(3.0)
    assert np.array_equal(c.y, d.y)                           # reset: the stream starts again at step 0
    # back to T = 0: deterministic again (DOP853), whatever the stream
    c.set_parameters(c.params.replace(temperature=0.0))
    e.set_parameters(e.params.replace(temperature=0.0))
    steps = c.stats.nsteps
    c.advance(4.0)
    assert c.stats.fallbacks == 0 and c.stats.nsteps > steps and c.temperature == 0.0
    # an adiabatic body: a new temperature sets its thermal energy C T at once; other changes keep it
    body = Integrator(SimParameters(**ADIABATIC))
    body.advance(20.0)
    heated = body.temperature
    assert heated > ADIABATIC["temperature"]
    body.set_parameters(body.params.replace(d=0.2))
    assert body.temperature == heated
    body.set_parameters(body.params.replace(temperature=0.03))
    assert body.temperature == 0.03 and body.current().temperature[0] == 0.03


def test_a_thermal_blow_up_stops_the_run_and_says_why():
    # a dilational rate that overflows the first RK4 step; its DOP853 redo fails as well
    params = SimParameters(temperature=0.01, initial_dilational_momentum=[0.0, 0.0, 1e150])
    result = simulate(params, 10.0, 0.5)
    assert result.blow_up is not None and result.blow_up.t == pytest.approx(0.5 / math.ceil(0.5 / params.sde_step))
    assert "round-off" in result.blow_up.reason and result.stats.fallbacks == 1
    assert np.isfinite(result.trajectory.y).all() and result.trajectory.t.tolist() == [0.0]   # no NaN sample
    integ = Integrator(params)
    with pytest.raises(BlowUpError):
        integ.advance(1.0)
    with pytest.raises(BlowUpError):
        integ.advance(2.0)                                      # it stays stopped until reset
    row = run_batch(Bodies.from_parameters([params]), 10.0, 0.5)[0]
    assert Verdict(int(_field(row, "verdict"))) == Verdict.BLEW_UP
    print(f"\nblow-up at t = {result.blow_up.t:.4g}: {result.blow_up.reason}")


def test_the_moment_bound_gets_a_thermal_margin():
    for values in (ISO, ADIABATIC):
        params = SimParameters(**values)
        p = pack_parameters(params)
        x = np.empty(N_THERMAL_STATE)
        thermal.start_state(initial_state(params), p, x)
        pk = np.empty_like(p)
        sde.prepare(x, p, pk)
        energy = sde.mechanical_energy(x, p)
        margin = params.heat_capacity * params.temperature if params.adiabatic else sde.THERMAL_MARGIN * params.temperature
        expected = params.rest_moments + 2.0 * np.sqrt(2.0 * params.sigma * (energy + margin))
        assert np.allclose(p[P_MOMENT_LIMIT:P_MOMENT_LIMIT + 3], expected, rtol=1e-14)
        assert (pk[:3] == p[:3] * params.drift_factor).all()


# --- summaries under noise ---------------------------------------------------------------------

def _relaxed_bodies(temperature: float, n: int, seed: int) -> list[SimParameters]:
    base = SimParameters(temperature=temperature, sde_dt=0.05, seed=seed)
    moments, _ = centrifugal_equilibrium(base)
    return [base.replace(initial_rotvec=RELAXED_ROTVEC, initial_moments=moments)] * n


@pytest.mark.slow
def test_relaxed_at_t_above_0_means_within_the_thermal_spread():
    """Case (e) at T = 0.01: the rms precession angle is ~7°, so today's 5° never holds for 20 time
    units; within max(5°, θ_T(1e-4)) (θ_T = 29°) nearly every body is relaxed at t_end."""
    bodies = [SimParameters(temperature=0.01, sde_dt=0.05, seed=8)] * 40
    thermal_rows = run_batch(Bodies.from_parameters(bodies), 300.0, 0.05)
    plain_rows = run_batch(Bodies.from_parameters(bodies), 300.0, 0.05, DetectorSettings(thermal_level=1.0))
    relaxed = np.mean(_field(thermal_rows, "verdict") == int(Verdict.RELAXED))
    plain = np.mean(_field(plain_rows, "verdict") == int(Verdict.RELAXED))
    spread = thermal.thermal_spread(0.01, SimParameters(temperature=0.01).drift_scales[1], 1e-4)
    print(f"\nrelaxed at T = 0.01 (40 bodies, t_end 300): {relaxed:.2f} with theta_T = "
          f"{math.degrees(math.asin(spread)):.1f} deg, {plain:.2f} with 5 deg")
    assert relaxed >= 0.9 and plain <= 0.1
    assert np.all(_field(thermal_rows, "relaxation_time")[_field(thermal_rows, "verdict") == 1] > 0)


@pytest.mark.slow
def test_flip_threshold_follows_the_thermal_spread():
    """A relaxed body at T = 0.03 (thermal spread of e₂·Ŝ 0.19): with the fixed ±0.5 hysteresis the
    excursions inside the e₁ well count as flips; with max(0.5, A_T(1e-4)) = 0.81 they do not (the
    thermally activated reversals, rate ~4e-5, give a handful at most)."""
    bodies = _relaxed_bodies(0.03, 24, seed=9)
    scaled = run_batch(Bodies.from_parameters(bodies), 300.0, 0.05)
    plain = run_batch(Bodies.from_parameters(bodies), 300.0, 0.05, DetectorSettings(thermal_level=1.0))
    counted, spurious = _field(scaled, "flips").sum(), _field(plain, "flips").sum()
    print(f"\nflips of 24 relaxed bodies x 300 at T = 0.03: {counted:.0f} with the thermal hysteresis, "
          f"{spurious:.0f} with +-0.5")
    assert spurious >= 20 and counted <= 3


def test_the_thermal_verdict_and_zero_spin():
    # A_T(1e-4) ≥ 1 from T = |S|² a / (2 ln 1e4) = 0.042 (case e): no flips or relaxation are defined
    rows = run_batch(Bodies.from_parameters([SimParameters(temperature=0.08, sde_dt=0.05),
                                             SimParameters(temperature=0.02, sde_dt=0.05),
                                             SimParameters(temperature=0.02, sde_dt=0.05,
                                                           angular_momentum=[0, 0, 0])]), 60.0, 0.05)
    assert [Verdict(int(v)) for v in _field(rows, "verdict")] == [Verdict.THERMAL, Verdict.RELAXED,
                                                                  Verdict.NO_SPIN]
    assert np.isnan(_field(rows[2], "final_precession_angle")) and np.isnan(_field(rows[2], "relaxation_time"))
    assert _field(rows[2], "flips") == 0 and _field(rows[2], "K_rot") == 0
    settings = thermal.detector_settings(None, SimParameters(temperature=0.08))
    assert settings.flip_threshold > 1 and settings.relaxed_angle < 0 and settings.fit_min > 1
    assert thermal.detector_settings(None, SimParameters()) == DetectorSettings()


# --- adiabatic bookkeeping and the CLI -----------------------------------------------------------------

def test_adiabatic_run_keeps_e_mech_plus_thermal_energy_and_writes_it(tmp_path):
    params = SimParameters(**ADIABATIC)
    traj = simulate(params, 100.0, 0.5).trajectory
    total = traj.mechanical_energy + traj.thermal_energy
    print(f"\nadiabatic: max |E_mech + E_thermal - E_tot(0)| over t <= 100 at h = 0.05: {np.abs(total - total[0]).max():.2e}")
    assert np.abs(total - total[0]).max() < 2e-4 and traj.temperature[-1] > 3 * traj.temperature[0]
    assert np.allclose(traj.temperature[-1] - traj.temperature[0],
                       (traj.mechanical_energy[0] - traj.mechanical_energy[-1]) / params.heat_capacity, atol=1e-5)
    path = tmp_path / "a.csv"
    traj.write_csv(str(path))
    header = path.read_text().splitlines()[0].split(",")
    assert tuple(header) == ADIABATIC_CSV_COLUMNS
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert np.allclose(data[:, header.index("E_thermal")], params.heat_capacity * data[:, header.index("T")])


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "quasirigid-sim"), *map(str, args)], capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_cli_runs_at_a_temperature_and_refuses_bad_thermal_input_in_one_line(tmp_path):
    out = tmp_path / "t.csv"
    proc = _cli("run", "--temperature", 0.01, "--seed", 12, "--t-end", 20, "--csv", out, "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "stochastic steps" in proc.stdout and "final temperature T = 0.01" in proc.stdout
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert out.read_text().splitlines()[0] == ",".join(CSV_COLUMNS) and (data[:, CSV_COLUMNS.index("T")] == 0.01).all()
    again = tmp_path / "again.csv"
    assert _cli("run", "--temperature", 0.01, "--seed", 12, "--t-end", 20, "--csv", again,
                "--no-progress").returncode == 0
    assert again.read_bytes() == out.read_bytes()              # same seed, same path, same file
    adiabatic = tmp_path / "a.csv"
    proc = _cli("run", "--thermal", "adiabatic", "--heat-capacity", 30, "--temperature", 0.002, "--t-end", 10,
                "--csv", adiabatic, "--no-progress")
    assert proc.returncode == 0 and adiabatic.read_text().splitlines()[0] == ",".join(ADIABATIC_CSV_COLUMNS)
    for args, fragment in ((("--temperature", -1), "'temperature'"), (("--temperature", "nan"), "'temperature'"),
                           (("--seed", 1.5), "'seed'"), (("--seed", "x"), "'seed'"),
                           (("--thermal", "adiabatic"), "'heat_capacity'"),
                           (("--temperature", 0.01, "--sde-dt", 0.5), "'sde_dt'"),
                           (("--temperature", 0.01, "--heat-capacity", 0, "--thermal", "adiabatic"), "'heat_capacity'")):
        existing = tmp_path / "kept.csv"
        existing.write_text("kept")
        proc = _cli("run", *args, "--csv", existing, "--overwrite", "--no-progress")
        assert proc.returncode == 2 and fragment in proc.stderr, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
        assert existing.read_text() == "kept"                   # nothing written before the refusal


def test_the_sample_paths_temperature_column_is_the_adiabatic_bodys():
    params = SimParameters(**ADIABATIC)
    out, status = thermal.sample_paths([params] * 2, np.array([0.0, 5.0, 10.0]), workers=1)
    traj = simulate(params, 10.0, 5.0).trajectory
    assert status.tolist() == [0, 0]
    assert np.array_equal(out[0, :, -1], traj.temperature) and np.array_equal(out[0, :, :12], traj.y)
    assert out[1, 2, -1] != out[0, 2, -1]                    # stream 1 is another path


@pytest.mark.parametrize("sde_dt", [1e-19, 1e-300])
def test_a_tiny_sde_dt_is_stopped_by_the_step_limit_never_one_huge_step(sde_dt):
    # 1/1e-300 steps used to overflow numba's int (to a negative count) and became one step of h = 0.5
    from quasirigid_sim.core.dop853 import SolverStatus

    result = simulate(SimParameters(temperature=0.1, sde_dt=sde_dt), 1.0, 0.5)
    assert result.blow_up is not None and result.blow_up.status == SolverStatus.MAX_STEPS, result.blow_up
    assert result.stats.nsteps == 0 and result.trajectory.t.tolist() == [0.0]


@pytest.mark.parametrize("args, name, why", [
    (("--seed", 3), "seed", "only for a run with thermal noise"),
    (("--sde-dt", 0.01), "sde_dt", "only for a run with thermal noise"),
    (("--temperature", 0.01, "--model", "euler", "--seed", 3), "seed", "not the rigid model"),
    (("--temperature", 0.01, "--heat-capacity", 5), "heat_capacity", "only with --thermal adiabatic"),
])
def test_a_thermal_flag_the_run_would_ignore_is_refused(tmp_path, capsys, args, name, why):
    # these used to be accepted and silently ignored (a deterministic run draws no random numbers)
    kept = tmp_path / "kept.csv"
    kept.write_text("kept")
    assert cli_main(["run", *map(str, args), "--csv", str(kept), "--overwrite", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"'{name}'" in err and why in err and len(err.strip().splitlines()) == 1, err
    assert kept.read_text() == "kept"
