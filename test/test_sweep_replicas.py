"""Sweep replicas (issue 14): ``replicas: N`` adds a dimension ``replica`` of N independent paths per point.

Run (point p, replica r) draws its random numbers from the stream (p, r): replica 0 is the path of the spec
without replicas, the store does not depend on the chunking or on where it runs, and the replicas of one
point are independent samples of the point's distribution (a two-sample test against paths of other seeds).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import xarray as xr
from scipy import stats
from sweep_support import open_store as _open
from sweep_support import write_spec as _write

from quasirigid_sim.cli import main
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.layout import REPLICA_LIMIT, SUMMARY
from quasirigid_sim.sweep import SpecError, parse_spec, run_sweep
from quasirigid_sim.sweep.plot import median_interval, over_replicas

THERMAL = {"preset": "case_e", "t_end": 20.0, "temperature": 0.02, "seed": 3}
GRID = {"base": THERMAL, "axes": {"gamma": [0.1, 0.3], "d": [0.1, 0.2]}, "replicas": 3, "chunk": 4}


def _same(a: xr.Dataset, b: xr.Dataset, names: list[str]) -> None:
    for name in names:
        assert np.array_equal(a[name].values, b[name].values, equal_nan=a[name].dtype.kind == "f"), name


def test_the_replica_dimension_follows_the_contract_and_each_run_is_its_stream(tmp_path):
    spec = parse_spec(GRID)
    assert spec.dims == ("gamma", "d", "replica") and spec.shape == (2, 2, 3)
    assert (spec.points, spec.paths, spec.size) == (4, 3, 12)
    out = tmp_path / "r.zarr"
    run_sweep(spec, out, progress=False)
    ds = _open(out)
    assert dict(ds.sizes) == {"gamma": 2, "d": 2, "replica": 3, "axis": 3}
    assert ds["replica"].values.tolist() == [0, 1, 2] and ds["relaxation_time"].dims == ("gamma", "d", "replica")
    assert ds["M_final"].dims == ("gamma", "d", "replica", "axis") and int(ds["completed"].sum()) == 12
    # run k = p·3 + r is the point p's parameters with the random stream (p, r), bit for bit
    params = [spec.parameters(k) for k in range(12)]
    assert all(repr(params[k]) == repr(params[3 * (k // 3)]) for k in range(12))
    assert len({repr(p) for p in params}) == 4
    bodies = Bodies.from_parameters(params, streams=np.arange(12) // 3, replicas=np.arange(12) % 3)
    rows = run_batch(bodies, spec.t_end, spec.dt_out, spec.settings)
    for name in ("final_precession_angle", "flips", "steps"):
        assert np.array_equal(rows[:, SUMMARY.offset(name)], ds[name].values.ravel()), name
    # the replicas of a point are different paths
    angle = ds["final_precession_angle"].values
    assert all(np.unique(angle[g, d]).size == 3 for g in range(2) for d in range(2))


def test_replica_zero_is_the_spec_without_replicas_and_the_chunking_changes_nothing(tmp_path):
    with_replicas, without = tmp_path / "with.zarr", tmp_path / "without.zarr"
    one, odd = tmp_path / "one.zarr", tmp_path / "odd.zarr"
    run_sweep(parse_spec(GRID), with_replicas, progress=False)
    run_sweep(parse_spec({k: v for k, v in GRID.items() if k != "replicas"}), without, progress=False)
    run_sweep(parse_spec({**GRID, "chunk": 1}), one, progress=False)
    run_sweep(parse_spec({**GRID, "chunk": 5}), odd, progress=False)
    a, b = _open(with_replicas), _open(without)
    names = [n for n in b.data_vars if n != "completed"]
    _same(a.isel(replica=0), b, names)
    for other in (one, odd):
        _same(a, _open(other), names)


def test_a_random_design_with_replicas_resumes_to_the_same_store(tmp_path):
    spec = {"base": THERMAL, "samples": {"n": 3, "seed": 1, "design": "random", "ranges": {"gamma": [0.1, 0.3]}},
            "replicas": 4, "chunk": 3}
    whole, resumed = tmp_path / "whole.zarr", tmp_path / "resumed.zarr"
    run_sweep(parse_spec(spec), whole, progress=False)

    class Crash(Exception):
        pass

    def crash(written: int) -> None:
        if written == 2:
            raise Crash

    with pytest.raises(Crash):
        run_sweep(parse_spec(spec), resumed, progress=False, on_block=crash)
    assert 0 < int(_open(resumed)["completed"].sum()) < 12
    run_sweep(parse_spec(spec), resumed, resume=True, progress=False)
    a, b = _open(whole), _open(resumed)
    assert dict(a.sizes) == {"sample": 3, "replica": 4, "axis": 3} and a["gamma"].dims == ("sample",)
    assert a.identical(b)


def test_replicas_are_independent_samples_of_the_points_distribution():
    # 80 replicas of one point against 80 paths of 80 other seeds (stream 0 each): the same distribution of
    # the final precession angle if the replicas' streams are independent; two-sample Kolmogorov–Smirnov at
    # α = 1e-3 (replicas sharing numbers, or correlated, would put every replica near one value)
    n = 80
    spec = parse_spec({"base": {**THERMAL, "t_end": 15.0}, "axes": {"gamma": [0.3]}, "replicas": n, "chunk": n})
    replicas = run_batch(spec.bodies(np.arange(n)), spec.t_end, spec.dt_out, spec.settings)
    base = spec.parameters(0)
    others = [dataclasses.replace(base, seed=1000 + k) for k in range(n)]
    seeds = run_batch(Bodies.from_parameters(others, streams=np.zeros(n, dtype=int)), spec.t_end, spec.dt_out,
                      spec.settings)
    column = SUMMARY.offset("final_precession_angle")
    a, b = replicas[:, column], seeds[:, column]
    test = stats.ks_2samp(a, b)
    print(f"replicas: mean {a.mean():.4f} ± {a.std(ddof=1) / np.sqrt(n):.4f}, other seeds: {b.mean():.4f} ± "
          f"{b.std(ddof=1) / np.sqrt(n):.4f}; KS D = {test.statistic:.3f}, p = {test.pvalue:.3g}")
    assert test.pvalue > 1e-3
    assert np.unique(a).size == n


@pytest.mark.parametrize("replicas, allowed", [
    (0, "an integer in"), (-2, "an integer in"), (2.0, "an integer in"), (True, "an integer in"),
    (REPLICA_LIMIT + 1, "random streams' room"), ("3", "an integer in"),
])
def test_bad_replicas_are_refused_naming_the_key(tmp_path, replicas, allowed):
    with pytest.raises(SpecError, match=f"'replicas'.*{allowed}"):
        parse_spec({**GRID, "replicas": replicas})
    assert main(["sweep", str(_write(tmp_path, {**GRID, "replicas": replicas})), "--out",
                 str(tmp_path / "x.zarr")]) == 2
    assert not (tmp_path / "x.zarr").exists()


def test_replicas_need_thermal_noise_somewhere():
    deterministic = {"base": {"preset": "case_e", "t_end": 20.0}, "axes": {"gamma": [0.1]}, "replicas": 2}
    with pytest.raises(SpecError, match="'replicas'.*only where a run has thermal noise"):
        parse_spec(deterministic)
    with pytest.raises(SpecError, match="'replicas'.*only where a run has thermal noise"):
        parse_spec({**deterministic, "axes": {"temperature": [0.0]}})
    assert parse_spec({**deterministic, "axes": {"temperature": [0.0, 0.01]}}).shape == (2, 2)
    design = {"base": deterministic["base"], "samples": {"n": 2, "ranges": {"temperature": [0, 0.01]}}, "replicas": 2}
    assert parse_spec(design).dims == ("sample", "replica")
    adiabatic = {**deterministic, "base": {**deterministic["base"], "thermal": "adiabatic", "heat_capacity": 5.0}}
    assert parse_spec(adiabatic).paths == 2
    # a temperature on a body without dissipation has no noise either (SimParameters.thermal_noise)
    for base in ({"model": "euler", "temperature": 0.02}, {"temperature": 0.02, "d": 0.0, "gamma": 0.0}):
        with pytest.raises(SpecError, match="'replicas'.*only where a run has thermal noise"):
            parse_spec({**deterministic, "base": {**deterministic["base"], **base}, "axes": {"tilt": [0.1]}})
    rigid = {**deterministic, "base": {**deterministic["base"], "model": "euler", "temperature": 0.02}}
    with pytest.raises(SpecError, match="'replicas'.*only where a run has thermal noise"):
        parse_spec(rigid)                                          # a γ axis does not make a rigid body dissipate
    undamped = {**deterministic, "base": {**deterministic["base"], "temperature": 0.02, "d": 0.0, "gamma": 0.0}}
    assert parse_spec({**undamped, "axes": {"gamma": [0.0, 0.1]}}).paths == 2   # a point that dissipates


def test_a_seed_axis_without_noise_and_a_heat_capacity_axis_without_adiabatic_are_refused():
    cold = {"base": {"preset": "case_e", "t_end": 20.0}, "axes": {"seed": [1, 2]}}
    with pytest.raises(SpecError, match="'axes.seed'.*only where a run has thermal noise"):
        parse_spec(cold)
    assert parse_spec({**cold, "axes": {"seed": [1, 2], "temperature": [0.01]}}).shape == (2, 1)
    with pytest.raises(SpecError, match="'samples.ranges.heat_capacity'.*only with base.thermal: adiabatic"):
        parse_spec({"base": {**THERMAL}, "samples": {"n": 2, "ranges": {"heat_capacity": [1.0, 5.0]}}})


def test_maps_of_a_store_with_replicas_draw_the_median(tmp_path):
    out = tmp_path / "r.zarr"
    run_sweep(parse_spec({**GRID, "replicas": 5}), out, progress=False)
    ds = _open(out)
    reduced = over_replicas(ds)
    assert "replica" not in reduced.dims
    median = np.nanmedian(ds["final_precession_angle"].values, axis=-1)
    assert np.array_equal(reduced["final_precession_angle"].values, median)
    verdicts = ds["verdict"].values
    for g in range(2):
        for d in range(2):
            kinds, counts = np.unique(verdicts[g, d], return_counts=True)
            assert reduced["verdict"].values[g, d] == kinds[np.argmax(counts)]
    png = tmp_path / "map.png"
    assert main(["sweep-plot", str(out), "--x", "d", "--y", "gamma", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000


def test_distribution_over_replicas_is_drawn_for_chosen_points(tmp_path, capsys):
    out = tmp_path / "r.zarr"
    run_sweep(parse_spec({**GRID, "replicas": 6}), out, progress=False)
    png = tmp_path / "hist.png"
    assert main(["sweep-plot", str(out), "--distribution", "final_precession_angle", "--at", "gamma=0.1,d=0.2",
                 "--at", "gamma=0.3,d=0.1", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000 and f"wrote {png}" in capsys.readouterr().out
    assert main(["sweep-plot", str(out), "--distribution", "flips", "--out", str(tmp_path / "all.png")]) == 0
    bad = [
        (["--at", "gamma=0.1"], "'at'.*missing: d"),
        (["--at", "gamma=0.1,d=0.9"], "'at'.*within \\[0.1, 0.2\\]"),
        (["--at", "gamma=0.1,d=0.2000011"], "'at'.*within \\[0.1, 0.2\\]"),
        (["--at", "tilt=1,d=0.1"], "'at'.*a point dimension of the store: gamma, d"),
        (["--at", "gamma"], "'at'.*NAME=VALUE"),
        (["--at", "gamma=nan,d=0.1"], "'at'.*NAME=VALUE"),
        (["--x", "d", "--at", "gamma=0.1,d=0.1"], "'x'.*not with --distribution"),
    ]
    for extra, message in bad:
        capsys.readouterr()
        assert main(["sweep-plot", str(out), "--distribution", "relaxation_time", *extra, "--out",
                     str(tmp_path / "bad.png")]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and __import__("re").search(message, err), (extra, err)
        assert not (tmp_path / "bad.png").exists()
    assert main(["sweep-plot", str(out), "--distribution", "M_final", "--out", str(tmp_path / "bad.png")]) == 2
    assert "'distribution'" in capsys.readouterr().err
    assert main(["sweep-plot", str(out), "--at", "gamma=0.1,d=0.1", "--x", "d", "--y", "gamma", "--out",
                 str(tmp_path / "bad.png")]) == 2
    assert "only with --distribution" in capsys.readouterr().err


def test_a_store_without_replicas_has_no_distribution(tmp_path, capsys):
    out = tmp_path / "plain.zarr"
    run_sweep(parse_spec({k: v for k, v in GRID.items() if k != "replicas"}), out, progress=False)
    assert main(["sweep-plot", str(out), "--distribution", "relaxation_time", "--out", str(tmp_path / "h.png")]) == 2
    assert "replicas: N" in capsys.readouterr().err


def test_a_store_of_many_points_needs_at(tmp_path, capsys):
    out = tmp_path / "many.zarr"
    run_sweep(parse_spec({"base": {**THERMAL, "t_end": 2.0}, "axes": {"gamma": list(np.linspace(0.1, 0.3, 9))},
                          "replicas": 2, "chunk": 18}), out, progress=False)
    assert main(["sweep-plot", str(out), "--distribution", "relaxation_time", "--out", str(tmp_path / "h.png")]) == 2
    assert "the store has 9" in capsys.readouterr().err
    for flag in ("verdict", "completed"):
        assert main(["sweep-plot", str(out), "--distribution", flag, "--at", "gamma=0.1", "--out",
                     str(tmp_path / "h.png")]) == 2
        assert "'distribution'" in (err := capsys.readouterr().err) and "not a flag" in err, err
    assert main(["sweep-plot", str(out), "--x", "gamma", "--y", "gamma", "--out", str(tmp_path / "h.png")]) == 2
    err = capsys.readouterr().err
    assert "two grid dimensions for the maps (this one has gamma; --distribution" in err, err


def test_median_interval_covers_the_median_at_its_level():
    # the interval [x_(k), x_(j)] (1-based order statistics) holds the true median when k ≤ B < j for B, the
    # samples below it, binomial(n, ½): its exact coverage is at least the level, and simulated on 2000
    # samples of 50 of a standard normal (true median 0) it is that coverage within 4 standard errors
    n, trials = 50, 2000
    rng = np.random.default_rng(9)
    hits, bounds = 0, None
    for _ in range(trials):
        values = rng.standard_normal(n)
        _, lo, hi, reported = median_interval(values)
        hits += lo <= 0.0 <= hi
        ranks = (int(np.sum(values <= lo)), int(np.sum(values <= hi)))   # k and j
        assert bounds in (None, ranks)
        bounds = ranks
    k, j = bounds
    exact = stats.binom.cdf(j - 1, n, 0.5) - stats.binom.cdf(k - 1, n, 0.5)
    coverage, error = hits / trials, np.sqrt(exact * (1 - exact) / trials)
    print(f"ranks {k}, {j}: exact coverage {exact:.4f}, simulated {coverage:.4f} ± {error:.4f}")
    assert abs(coverage - exact) < 4 * error and exact >= 0.95 and j == n + 1 - k and reported == exact


def test_median_interval_reports_its_coverage_below_six_values_and_counts_nan_as_later():
    # n < 6: no pair of order statistics reaches 95 %; the whole range is returned with its coverage
    for n in range(1, 7):
        _, lo, hi, coverage = median_interval(np.arange(float(n)))
        assert (lo, hi) == (0.0, n - 1.0) and coverage == pytest.approx(1 - 2 * 0.5 ** n)
    assert median_interval(np.arange(6.0))[3] >= 0.95
    # a censored time: NaN is later than every value, so 7 NaN of 10 put the median beyond t_end
    censored = np.array([5.0, 6.0, 7.0] + [np.nan] * 7)
    assert median_interval(censored)[0] == np.inf
    assert median_interval(np.array([5.0, 6.0, 7.0, 8.0, np.nan]))[0] == 7.0
    assert np.isnan(median_interval(np.array([]))[0])


def test_a_censored_time_is_later_than_every_value_in_the_maps_median():
    times = xr.DataArray(np.array([[5.0, 6.0, 7.0, np.nan, np.nan], [5.0, np.nan, 7.0, 8.0, 9.0]]),
                         dims=("gamma", "replica"), attrs={"units": "time"})
    angle = times.copy(data=times.values)
    angle.attrs = {"units": "rad"}
    ds = xr.Dataset({"relaxation_time": times, "final_precession_angle": angle,
                     "verdict": (("gamma", "replica"), np.array([[1, 2, 2, 1, 1], [3, 3, 0, 0, 1]], dtype="int8"))})
    reduced = over_replicas(ds)
    assert np.array_equal(reduced["relaxation_time"].values, [7.0, 8.0])             # NaN as +∞
    assert np.array_equal(reduced["final_precession_angle"].values, [6.0, 7.5])      # NaN left out
    assert reduced["verdict"].values.tolist() == [1, 0]                              # ties: the smallest code
    more_than_half = ds.assign(relaxation_time=times.copy(data=[[5.0, np.nan, np.nan, np.nan, 1.0]] * 2))
    assert np.isnan(over_replicas(more_than_half)["relaxation_time"].values).all()


def test_the_distribution_figure_holds_every_value_and_the_censored_fraction(tmp_path):
    from quasirigid_sim.sweep.plot import draw_distributions

    rng = np.random.default_rng(4)
    values = rng.standard_normal((1, 65_536))                  # the most replicas: 'auto' wants > 80 bins
    values[0, :1000] = np.nan                                   # not relaxed by t_end
    ds = xr.Dataset({"relaxation_time": (("gamma", "replica"), values, {"units": "time"}),
                     "completed": (("gamma", "replica"), np.ones_like(values, dtype="int8"))},
                    coords={"gamma": [0.1]}, attrs={"t_end": 300.0})
    fig = draw_distributions(ds, "relaxation_time", [{"gamma": 0}])
    hist_ax, ecdf_ax = fig.axes[:2]
    patch = hist_ax.patches[0].get_path().vertices
    assert patch[:, 0].min() <= np.nanmin(values) and patch[:, 0].max() >= np.nanmax(values)   # every value
    line = ecdf_ax.lines[0]
    assert line.get_ydata()[0] == 0.0 and line.get_ydata()[-1] == pytest.approx(64_536 / 65_536)
    text = hist_ax.get_legend().get_texts()[0].get_text()
    assert "64536 of 65536 with a value" in text and "(95 %)" in text


def test_a_sample_is_chosen_by_its_index_and_labelled_with_its_design_values(tmp_path, capsys):
    spec = {"base": THERMAL, "samples": {"n": 2, "seed": 1, "design": "random", "ranges": {"gamma": [0.1, 0.3]}},
            "replicas": 3}
    out = tmp_path / "s.zarr"
    run_sweep(parse_spec(spec), out, progress=False)
    ds = _open(out)
    from quasirigid_sim.sweep.plot import _point_label

    assert _point_label(ds, {"sample": 1}) == f"sample 1, gamma = {float(ds['gamma'].values[1]):.4g}"
    assert main(["sweep-plot", str(out), "--distribution", "K_rot", "--at", "sample=1", "--out",
                 str(tmp_path / "k.png")]) == 0
    capsys.readouterr()
    assert main(["sweep-plot", str(out), "--distribution", "K_rot", "--at", "sample=1.5", "--out",
                 str(tmp_path / "bad.png")]) == 2
    assert "an integer sample index in [0, 1]" in capsys.readouterr().err


@pytest.mark.slow
def test_a_local_cluster_gives_the_same_replicas(tmp_path):
    local, dask = tmp_path / "local.zarr", tmp_path / "dask.zarr"
    spec = _write(tmp_path, GRID)
    assert main(["sweep", str(spec), "--out", str(local), "--no-progress"]) == 0
    assert main(["sweep", str(spec), "--out", str(dask), "--workers", "2", "--no-progress"]) == 0
    assert _open(dask).identical(_open(local)) and _open(local).sizes["replica"] == 3


def test_an_unwritable_out_is_refused_before_any_chunk_runs(tmp_path, monkeypatch):
    # the store is created once the first chunks are submitted: its path is checked before, or a costly
    # first chunk was computed (on every core) before the refusal
    import os
    from pathlib import Path

    from quasirigid_sim.core.parameters import ParameterError
    from quasirigid_sim.sweep import runner

    calls = []
    real = runner.run_bodies
    monkeypatch.setattr(runner, "run_bodies", lambda *a, **k: calls.append(1) or real(*a, **k))
    # /proc takes no directory, even from root (these tests may run as root: a chmod would not stop it)
    for out in (Path("/proc") / f"quasirigid-{os.getpid()}.zarr", tmp_path / "missing" / "x.zarr"):
        with pytest.raises(ParameterError, match="'out'.*a path where the store can be written"):
            run_sweep(parse_spec(GRID), out, progress=False)
    assert calls == []


def test_a_ctrl_c_while_the_template_is_written_leaves_no_hidden_sibling(tmp_path):
    import os
    import signal
    import threading
    import time

    from quasirigid_sim.sweep import SweepInterrupted

    spec = parse_spec({"base": {"preset": "case_e", "t_end": 0.1}, "chunk": 100_000,
                       "samples": {"n": 1_000_000, "seed": 2, "design": "random", "ranges": {"gamma": [0.1, 0.3]}}})
    out = tmp_path / "big.zarr"
    seen = threading.Event()

    def interrupt_when_creating() -> None:
        while not seen.is_set():
            if list(tmp_path.glob(".big.zarr.*.creating")):
                seen.set()
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.001)   # the creation takes ~1 s: a poll per ms, not a loop holding the GIL

    watcher = threading.Thread(target=interrupt_when_creating, daemon=True)
    watcher.start()
    try:
        with pytest.raises(SweepInterrupted):
            run_sweep(spec, out, progress=False)
    finally:   # the watcher never outlives the test
        seen.set()
    assert list(tmp_path.glob(".big.zarr.*")) == []                  # no half-written template beside it
    assert (out / ".zmetadata").exists()                              # the template was finished, then the stop
    run_sweep(spec, out, resume=True, progress=False)
    assert int(_open(out)["completed"].sum()) == 1_000_000
