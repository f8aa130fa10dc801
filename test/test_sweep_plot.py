"""sweep-plot on real grids (issue 16 part 1): log axes, cells on their edges, verdict regions, fit vs theory by γ.

The figure is checked through matplotlib's own objects (axis scales, tick locations, colour bars,
collections), not by pixels; bad --log / --var / --dpi are one line, exit 2, checked after the output.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import PathCollection, QuadMesh
from matplotlib.colors import LogNorm

from quasirigid_sim.cli import main
from quasirigid_sim.sweep import parse_spec, run_sweep
from quasirigid_sim.sweep.plot import MAX_MARKERS, cell_edges, draw_sweep, is_geometric, stored_spec

#: the README's map at a short horizon: small d has not relaxed by t_end, so there are verdict regions
LOG_GRID = {"base": {"preset": "case_e", "t_end": 150.0}, "chunk": 576,
            "axes": {"d": {"logspace": [-3, 0, 48]}, "gamma": {"logspace": [-3, 0, 48]}}}
SMALL = {"base": {"preset": "case_e", "t_end": 5.0}, "axes": {"d": [0.0, 0.2], "gamma": [0.0, 0.5]}, "chunk": 2}


@pytest.fixture(scope="module")
def log_store(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("logmap") / "log.zarr"
    run_sweep(parse_spec(LOG_GRID), out, progress=False)
    return out


@pytest.fixture(scope="module")
def small_store(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("small") / "small.zarr"
    run_sweep(parse_spec(SMALL), out, progress=False)
    return out


def _figure(store: Path, **kw):
    ds = xr.open_zarr(store).load()
    return ds, draw_sweep(ds, stored_spec(ds), "d", "gamma", **kw)


def _ticks_in_view(axis) -> int:
    lo, hi = sorted(axis.get_view_interval())
    return sum(lo <= t <= hi for t in axis.get_majorticklocs())


def test_geometric_axes_are_detected_and_cells_sit_between_points():
    assert is_geometric(np.logspace(-3, 0, 48)) and is_geometric([0.5, 1, 2])
    assert not is_geometric(np.linspace(0.1, 1, 48)) and not is_geometric([0.0, 0.1, 1.0])
    assert not is_geometric([1.0, 2.0]) and not is_geometric([0.1, 0.2, 0.3])
    edges = cell_edges(np.logspace(-3, 0, 4), log=True)
    np.testing.assert_allclose(np.log10(edges), [-3.5, -2.5, -1.5, -0.5, 0.5])
    np.testing.assert_allclose(cell_edges(np.array([0.0, 0.2, 0.3]), log=False), [-0.1, 0.1, 0.25, 0.35])


@pytest.mark.slow
def test_a_48_by_48_log_grid_gets_log_axes_readable_ticks_region_lines_and_a_gamma_colour_bar(log_store):
    ds, fig = _figure(log_store, log=(True, True))
    maps, theory = fig.axes[:2], fig.axes[2]
    for ax in maps:
        assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
        # matplotlib's LogLocator: one tick per decade in view (1e-3 … 1e0), not 48 labels
        assert _ticks_in_view(ax.xaxis) == 4 and _ticks_in_view(ax.yaxis) == 4
        mesh = next(c for c in ax.collections if isinstance(c, QuadMesh))
        assert mesh.get_array().size == 48 * 48
        # the cells' outer edges: half a grid step (in log) beyond the first and last points
        (x0, y0), (x1, y1) = mesh.get_coordinates()[0, 0], mesh.get_coordinates()[-1, -1]
        step = 3 / 47
        assert np.log10([x0, x1, y0, y1]) == pytest.approx([-3 - step / 2, step / 2] * 2)
        # more than MAX_MARKERS per axis: no verdict markers, lines between verdict regions instead
        assert 48 > MAX_MARKERS and not any(isinstance(c, PathCollection) for c in ax.collections)
        assert ax.get_legend().get_title().get_text() == "verdict regions"
    verdicts = ds["verdict"].values
    assert len(np.unique(verdicts)) > 1, "the grid should hold more than one verdict (else no region line)"
    assert any(len(c.get_paths()) for ax in maps for c in ax.collections if not isinstance(c, QuadMesh))
    # fit vs theory: one colour bar per map and one for γ, on a log scale spanning the fitted points' γ
    bars = [ax for ax in fig.axes[3:]]
    assert len(bars) == 3
    points = [c for c in theory.collections if isinstance(c, PathCollection)]
    assert points and all(isinstance(c.norm, LogNorm) for c in points)
    fitted = ds["tail_fit"].values == 0
    gamma = np.broadcast_to(ds["gamma"].values[None, :], fitted.shape)
    assert points[0].norm.vmin == pytest.approx(gamma[fitted].min())
    assert points[0].norm.vmax == pytest.approx(gamma[fitted].max())
    assert bars[-1].get_ylabel() == "γ" and bars[-1].get_yscale() == "log"
    assert theory.get_xscale() == "log"
    # every fitted point is drawn once: against tail_rate_theory, or (flagged) against the linear theory
    assert sum(len(c.get_offsets()) for c in points) == int(fitted.sum())


@pytest.mark.slow
def test_the_log_map_is_written_with_auto_detected_log_axes_and_a_chosen_variable(log_store, tmp_path):
    png = tmp_path / "map.png"
    assert main(["sweep-plot", str(log_store), "--x", "d", "--y", "gamma", "--out", str(png), "--var",
                 "tail_rate_theory", "--dpi", "60"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ds, fig = _figure(log_store, var="tail_rate_theory", log=(False, True))
    assert fig.axes[0].get_xscale() == "linear" and fig.axes[0].get_yscale() == "log"
    assert fig.axes[0].get_title().startswith("tail rate theory")


def test_a_small_linear_grid_keeps_its_markers_on_linear_axes(small_store):
    _, fig = _figure(small_store)
    for ax in fig.axes[:2]:
        assert ax.get_xscale() == "linear" and ax.get_yscale() == "linear"
        assert any(isinstance(c, PathCollection) for c in ax.collections)   # verdict markers, ≤ 20 per axis


def _one_line_exit_2(capsys, argv: list[str], fragment: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and fragment in err, err


@pytest.mark.parametrize("args, fragment", [
    (["--log", "both"], "'log'"),          # d = 0 and γ = 0 on a log axis
    (["--log", "x"], "d has 0"),
    (["--log", "sideways"], "auto | x | y | both | none"),
    (["--var", "no_such"], "missing"),
    (["--var", "M_final"], "not a scalar per point"),       # a vector along 'axis'
    (["--dpi", "0"], "'dpi'"),
])
def test_bad_log_var_or_dpi_is_one_line_and_draws_nothing(tmp_path, capsys, small_store, args, fragment):
    png = tmp_path / "map.png"
    _one_line_exit_2(capsys, ["sweep-plot", str(small_store), "--x", "d", "--y", "gamma", "--out", str(png),
                              *args], fragment)
    assert not png.exists()


def test_the_output_is_checked_before_the_variable(tmp_path, capsys, small_store):
    _one_line_exit_2(capsys, ["sweep-plot", str(small_store), "--x", "d", "--y", "gamma", "--out",
                              str(tmp_path / "missing" / "map.png"), "--var", "no_such"], "'out'")
