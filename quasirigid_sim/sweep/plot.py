"""Maps of a sweep: a variable and the tail rate over two swept parameters, and the fitted tail rate vs theory;
and the distribution of a variable over the replicas of chosen points.

Grid axes spaced geometrically (``logspace``) are drawn on log axes, others on linear ones, with
matplotlib's locators; each point is a cell of ``pcolormesh`` on the cell edges (midpoints, geometric on a
log axis). Verdicts are markers on grids of at most MAX_MARKERS per axis, else the lines between verdict
regions. The third panel plots the fitted rate against ``tail_rate_theory`` (docs/physics.md, "Tail rate of
a lightly damped shape") where it applies and against the linear theory where it is flagged, coloured by γ.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..core.analysis import linear_tail_rate
from ..core.outputs import check_output
from ..core.parameters import ParameterError
from ..core.summary import TailFit, TailTheory, Verdict
from .spec import SpecError, SweepSpec, parse_spec

#: the variables the maps read
PLOTTED = ("relaxation_time", "tail_rate", "verdict", "last_flip_time", "tail_fit", "completed")
#: the most verdict markers per axis that stay readable; above it, lines between verdict regions
MAX_MARKERS = 20
#: the band about fit = theory where docs/physics.md claims the (extended) theory holds
THEORY_BAND = 0.05
LOG_CHOICES = ("auto", "x", "y", "both", "none")

VERDICT_MARKERS = {Verdict.FLIPPING: ("X", "tab:red"), Verdict.RELAXED: ("o", "tab:green"),
                   Verdict.PRECESSING: ("s", "tab:orange"), Verdict.INTERMEDIATE: ("^", "tab:purple"),
                   Verdict.MINOR_AXIS: ("v", "tab:brown"), Verdict.BLEW_UP: ("*", "black"),
                   Verdict.UNFINISHED: ("d", "grey")}


def stored_spec(ds: Any, store: Path | str = "") -> SweepSpec:
    """The spec a sweep Dataset was run from (its ``spec`` attribute), or ParameterError naming 'store'."""
    import json

    try:
        return parse_spec(json.loads(ds.attrs["spec"]))
    except (KeyError, TypeError, ValueError) as err:   # missing, not JSON, or not a spec (SpecError)
        raise ParameterError("store", str(store), f"a sweep store with its 'spec' attribute ({type(err).__name__}: "
                             f"{str(err)[:120]})") from None


def theory_rates(ds: Any, spec: SweepSpec | None = None) -> np.ndarray:
    """The linear theory's tail rate at every parameter point of a sweep Dataset (flattened, C order; one
    value for all the replicas of a point)."""
    spec = spec or stored_spec(ds)
    return np.array([linear_tail_rate(spec.parameters(i * spec.paths)) for i in range(spec.points)])


def output_formats() -> list[str]:
    """Image formats matplotlib can write (the extension of --out)."""
    from matplotlib.figure import Figure

    return sorted(Figure().canvas.get_supported_filetypes())


def check_plot_output(out: Path, overwrite: bool) -> Path:
    """``out`` if an image can be written there (new, or ``overwrite``), else ParameterError naming 'out'."""
    out = check_output("out", out, overwrite)
    formats = output_formats()
    if out.suffix[1:].lower() not in formats:
        raise ParameterError("out", str(out), "an image path ending in ." + ", .".join(formats))
    return out


def open_store(store: Path) -> Any:
    """The Dataset of a sweep store (loaded), checked: the variables the plots read, its spec, and computed
    points; ParameterError naming 'store'."""
    import xarray as xr

    try:
        ds = xr.open_zarr(store).load()
    except Exception as err:   # not a Zarr store, or a damaged one: zarr and xarray raise many kinds
        raise ParameterError("store", str(store), f"a sweep store xarray can read ({type(err).__name__})") from None
    missing = [name for name in PLOTTED if name not in ds]
    if missing:
        raise ParameterError("store", str(store), "a sweep store with the variables " + ", ".join(PLOTTED)
                             + " (missing: " + ", ".join(missing) + ")")
    spec = stored_spec(ds, store)
    if not int(ds["completed"].sum()):
        raise ParameterError("store", str(store), f"a store with computed points (no computed points: 0 of "
                             f"{spec.size} completed; run the sweep, or --resume it)")
    return ds


def open_sweep(store: Path, x: str, y: str) -> tuple[Any, SweepSpec]:
    """The Dataset of a sweep store (loaded) and its spec, checked for a map over (x, y)."""
    ds = open_store(store)
    spec = stored_spec(ds, store)
    grid = [d for d in ds.dims if d not in ("axis", "replica")]
    for name, key in ((x, "x"), (y, "y")):
        if name not in grid:
            raise SpecError(key, "a grid dimension of the sweep: " + ", ".join(grid), name)
    if x == y:
        raise SpecError("y", f"a grid dimension other than --x {x}: " + ", ".join(d for d in grid if d != x), y)
    return ds, spec


def is_geometric(values: np.ndarray) -> bool:
    """True for three or more positive values in a geometric (and not an arithmetic) progression."""
    v = np.asarray(values, dtype=float)
    if v.size < 3 or not (v > 0).all():
        return False
    steps = np.diff(np.log(v))
    return bool(np.allclose(steps, steps[0], rtol=1e-6, atol=0) and not np.allclose(np.diff(v), v[1] - v[0],
                                                                                      rtol=1e-6, atol=0))


def cell_edges(values: np.ndarray, log: bool) -> np.ndarray:
    """Edges of the cells centred on ``values``: midpoints (geometric ones on a log axis), the ends mirrored."""
    v = np.log(np.asarray(values, dtype=float)) if log else np.asarray(values, dtype=float)
    if v.size == 1:
        edges = v[0] + np.array([-0.5, 0.5]) * (1.0 if log else max(abs(v[0]), 1.0))
    else:
        mid = 0.5 * (v[1:] + v[:-1])
        edges = np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])
    return np.exp(edges) if log else edges


def log_axes(ds: Any, x: str, y: str, log: str) -> tuple[bool, bool]:
    """(log x, log y): detected (``auto``) or as --log says; ParameterError naming 'log' for a non-positive value."""
    if log not in LOG_CHOICES:
        raise ParameterError("log", log, " | ".join(LOG_CHOICES))
    if log == "auto":
        return is_geometric(ds[x].values), is_geometric(ds[y].values)
    wanted = (log in ("x", "both"), log in ("y", "both"))
    for name, on in zip((x, y), wanted, strict=True):
        values = np.asarray(ds[name].values, dtype=float)
        if on and not (values > 0).all():
            raise ParameterError("log", log, f"a log axis of positive values only ({name} has "
                                 f"{values[~(values > 0)][0]:g}; --log none or the other axis)")
    return wanted


def scalar_variables(ds: Any) -> list[str]:
    """The store's numeric variables with one number per run (what --var may name)."""
    grid = {d for d in ds.dims if d != "axis"}
    return sorted(name for name, v in ds.data_vars.items()
                  if set(v.dims) <= grid and v.dims and np.issubdtype(v.dtype, np.number))


def check_variable(ds: Any, var: str) -> str:
    """``var`` if it is a scalar variable of the store, else ParameterError naming 'var'."""
    allowed = scalar_variables(ds)
    if var not in allowed:
        why = "missing" if var not in ds.variables else "not a scalar per point"
        raise ParameterError("var", var, f"a scalar variable of the store ({why}): " + ", ".join(allowed))
    return var


def _verdicts(ax: Any, xs: np.ndarray, ys: np.ndarray, view: Any) -> None:
    """Markers (and last flip times) on small grids; lines between verdict regions on large ones."""
    from matplotlib.lines import Line2D

    verdict = view["verdict"].values.astype(float)
    verdict[view["completed"].values == 0] = np.nan
    if xs.size <= MAX_MARKERS and ys.size <= MAX_MARKERS:
        gx, gy = np.meshgrid(xs, ys)
        for v, (marker, colour) in VERDICT_MARKERS.items():
            here = verdict == int(v)
            if here.any():
                ax.scatter(gx[here], gy[here], marker=marker, c=colour, s=40, label=v.label, edgecolors="white",
                           linewidths=0.5)
        last = view["last_flip_time"].values
        for j in range(ys.size):
            for i in range(xs.size):
                if np.isfinite(last[j, i]) and verdict[j, i] != int(Verdict.FLIPPING):
                    ax.annotate(f"{last[j, i]:.0f}", (xs[i], ys[j]), textcoords="offset points", xytext=(0, 8),
                                ha="center", fontsize=7, color="white")
        return
    handles = []
    for v, (_, colour) in VERDICT_MARKERS.items():
        here = (verdict == int(v)).astype(float)
        if here.any() and not here.all() and min(xs.size, ys.size) > 1:
            ax.contour(xs, ys, here, levels=[0.5], colors=[colour], linewidths=1.2)
        if here.any():
            handles.append(Line2D([], [], color=colour, lw=1.2, label=f"{v.label} ({int(here.sum())})"))
    ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.7, title="verdict regions",
              title_fontsize=7)


def _colour_values(ds: Any, spec: SweepSpec, name: str = "gamma") -> np.ndarray:
    """γ (mean over the axes) of every parameter point, flattened (C order), from the spec."""
    return np.array([float(np.mean(getattr(spec.parameters(i * spec.paths), name))) for i in range(spec.points)])


def _theory_panel(fig: Any, ax: Any, ds: Any, spec: SweepSpec) -> None:
    """Fitted tail rate against the theory, coloured by γ, the band where the theory holds shaded."""
    from matplotlib.colors import LogNorm, Normalize

    fitted = ds["tail_rate"].values.ravel()
    # computed points only: an uncomputed one reads tail_fit 0 (a NaN stored as an int)
    ok = (ds["tail_fit"].values.ravel() == int(TailFit.OK)) & (ds["completed"].values.ravel() == 1)
    ok &= np.isfinite(fitted)
    linear = theory_rates(ds, spec)
    if "tail_rate_theory" in ds and "tail_theory" in ds:
        extended = ds["tail_rate_theory"].values.ravel()
        applies = ok & (ds["tail_theory"].values.ravel() == int(TailTheory.OK))
    else:   # a store from before tail_rate_theory: the linear theory everywhere
        extended, applies = linear, ok
    flagged = ok & ~applies
    gamma = _colour_values(ds, spec)
    shown = gamma[ok]
    norm = (LogNorm(shown.min(), shown.max()) if shown.size and shown.min() > 0 and shown.max() > shown.min()
            else Normalize())
    theory = np.where(applies, extended, linear)
    if ok.any():
        points = ax.scatter(theory[applies], fitted[applies], s=10, c=gamma[applies], norm=norm, cmap="plasma",
                            label=f"tail_rate_theory ({int(applies.sum())})")
        if flagged.any():
            ax.scatter(theory[flagged], fitted[flagged], s=14, marker="x", c=gamma[flagged], norm=norm,
                       cmap="plasma", linewidths=0.8, label=f"flagged: linear theory ({int(flagged.sum())})")
        fig.colorbar(points, ax=ax, label="γ")
        lo = min(theory[ok].min(), fitted[ok].min()) / 1.1
        hi = max(theory[ok].max(), fitted[ok].max()) * 1.1
        line = np.array([lo, hi])
        ax.plot(line, line, "k--", lw=1, label="fit = theory")
        ax.fill_between(line, (1 - THEORY_BAND) * line, (1 + THEORY_BAND) * line, color="grey", alpha=0.25,
                        label=f"±{THEORY_BAND:.0%}: where the theory holds")
        if lo > 0:
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.legend(fontsize=7, loc="upper left")
    ax.set_xlabel("theory (docs/physics.md): extended where it applies, else linear")
    ax.set_ylabel("fitted tail rate (1/time)")
    ax.set_title(f"tail rate: fit vs theory ({int(ok.sum())} points fitted)")


def _mode(values: np.ndarray, axis: int) -> np.ndarray:
    """The most frequent value along ``axis`` (the smallest of equally frequent ones)."""
    moved = np.moveaxis(values, axis, -1)
    flat = moved.reshape(-1, moved.shape[-1])
    out = np.empty(flat.shape[0], dtype=values.dtype)
    for i, row in enumerate(flat):
        kinds, counts = np.unique(row, return_counts=True)
        out[i] = kinds[np.argmax(counts)]
    return out.reshape(moved.shape[:-1])


def over_replicas(ds: Any) -> Any:
    """``ds`` with its ``replica`` dimension reduced, what the maps draw: the median of a float variable
    (of the replicas with a value: NaN only where none has one), the most frequent value of an integer
    one (verdict, flips, the flags), ``completed`` where every replica is. A Dataset without replicas
    is returned as it is."""
    if "replica" not in ds.dims:
        return ds
    import xarray as xr

    reduced = {}
    for name, var in ds.data_vars.items():
        if "replica" not in var.dims:
            reduced[name] = var
        elif name == "completed":
            reduced[name] = var.min("replica")
        elif np.issubdtype(var.dtype, np.floating):
            reduced[name] = var.median("replica", skipna=True)
        else:
            reduced[name] = xr.apply_ufunc(_mode, var, input_core_dims=[["replica"]], kwargs={"axis": -1})
        reduced[name].attrs = var.attrs
    return xr.Dataset(reduced, attrs=ds.attrs).drop_vars("replica", errors="ignore")


def draw_sweep(ds: Any, spec: SweepSpec, x: str, y: str, var: str = "relaxation_time",
               log: tuple[bool, bool] = (False, False)) -> Any:
    """The figure: maps of ``var`` and the tail rate over (x, y) with the verdicts, and fit vs theory.

    With replicas, each cell is the median over a point's replicas (:func:`over_replicas`)."""
    from matplotlib.figure import Figure

    replicas = ds.sizes.get("replica")
    ds = over_replicas(ds)
    others = [d for d in ds.dims if d not in (x, y, "axis")]
    view = ds.isel({d: 0 for d in others}).transpose(y, x, ...)
    xs, ys = np.asarray(view[x].values, dtype=float), np.asarray(view[y].values, dtype=float)
    fig = Figure(figsize=(17, 4.8), layout="constrained")
    axes = fig.subplots(1, 3)
    units = {name: ds[name].attrs.get("units", "") for name in (var, "tail_rate")}
    for ax, name in ((axes[0], var), (axes[1], "tail_rate")):
        values = np.asarray(view[name].values, dtype=float)
        mesh = ax.pcolormesh(cell_edges(xs, log[0]), cell_edges(ys, log[1]), values, shading="flat", cmap="viridis")
        label = name.replace("_", " ") + (f" ({units[name]})" if units[name] not in ("", "1") else "")
        fig.colorbar(mesh, ax=ax, label=label)
        ax.set_xscale("log" if log[0] else "linear")
        ax.set_yscale("log" if log[1] else "linear")
        _verdicts(ax, xs, ys, view)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        where = [f"{d} = {ds[d].values[0]:g}" for d in others]
        if replicas:
            where.append(f"median of {replicas} replicas")
        ax.set_title(label + (f" ({', '.join(where)})" if where else ""))
    _theory_panel(fig, axes[2], ds, spec)
    return fig


def plot_sweep(store: Path, x: str, y: str, out: Path, overwrite: bool = False, log: str = "auto",
               var: str = "relaxation_time", dpi: int = 110) -> Path:
    """Draw :func:`draw_sweep` of a sweep store into ``out``.

    The output path is checked first, then the store, --var and --log (ParameterError / SpecError, nothing
    drawn). ``log``: auto (geometric axes), x, y, both or none.
    """
    out = check_plot_output(Path(out), overwrite)
    if not (isinstance(dpi, int) and 10 <= dpi <= 1200):
        raise ParameterError("dpi", dpi, "an integer 10 … 1200")
    if log not in LOG_CHOICES:
        raise ParameterError("log", log, " | ".join(LOG_CHOICES))
    ds, spec = open_sweep(Path(store), x, y)
    check_variable(ds, var)
    fig = draw_sweep(ds, spec, x, y, var, log_axes(ds, x, y, log))
    try:
        fig.savefig(out, dpi=dpi)
    except OSError as err:
        raise ParameterError("out", str(out), f"a writable path ({err.strerror})") from None
    return out


#: points drawn without --at: every point of a store with at most this many
MAX_DEFAULT_POINTS = 8


def parse_at(text: str) -> dict[str, float]:
    """``NAME=VALUE[,NAME=VALUE…]`` (one --at) as {name: value}; ParameterError naming 'at'."""
    chosen: dict[str, float] = {}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name.strip() or not math.isfinite(number) or name.strip() in chosen:
            raise ParameterError("at", text, "NAME=VALUE[,NAME=VALUE…]: a point dimension of the store each, a "
                                 "finite number, no name twice (e.g. temperature=0.005,d=0.1 or sample=12)")
        chosen[name.strip()] = number
    return chosen


def select_points(ds: Any, chosen: list[dict[str, float]]) -> list[dict[str, int]]:
    """The index of each chosen point along the store's point dimensions: a grid value nearest the one given
    (within the axis's extent), a sample by its index; ParameterError naming 'at' for any other."""
    dims = [d for d in ds.dims if d not in ("axis", "replica")]
    if not chosen:
        points = int(np.prod([ds.sizes[d] for d in dims]))
        if points > MAX_DEFAULT_POINTS:
            raise ParameterError("at", "(none)", f"--at for the points to draw: the store has {points} (more than "
                                 f"{MAX_DEFAULT_POINTS}); its point dimensions: " + ", ".join(dims))
        return [dict(zip(dims, map(int, index), strict=True))
                for index in np.ndindex(*[ds.sizes[d] for d in dims])]
    selected = []
    for given in chosen:
        unknown = [n for n in given if n not in dims]
        if unknown:
            raise ParameterError("at", unknown[0], "a point dimension of the store: " + ", ".join(dims))
        missing = [d for d in dims if d not in given and ds.sizes[d] > 1]
        if missing:
            raise ParameterError("at", ",".join(f"{k}={v:g}" for k, v in given.items()),
                                 "a value for every point dimension with more than one value (missing: "
                                 + ", ".join(missing) + ")")
        index = {}
        for d in dims:
            values = np.asarray(ds[d].values, dtype=float)
            if d not in given:
                index[d] = 0
                continue
            value = given[d]
            span = max(abs(values).max(), 1.0) * 1e-9
            if not values.min() - span <= value <= values.max() + span:
                raise ParameterError("at", f"{d}={value:g}", f"a value of {d} within [{values.min():g}, "
                                     f"{values.max():g}] (the store's)")
            index[d] = int(np.argmin(np.abs(values - value)))
        selected.append(index)
    return selected


def median_interval(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """The median of the finite ``values`` and its distribution-free confidence interval [x₍ₖ₎, x₍ₙ₋ₖ₊₁₎]:
    it holds the true median when k ≤ B ≤ n − k for B ~ binomial(n, ½) (the values below it), so k is
    the largest with 2 P(B ≤ k − 1) ≤ 1 − level (the whole range where none is: n < 6 at 95 %). NaN if
    there is no finite value."""
    from scipy.stats import binom

    finite = np.sort(values[np.isfinite(values)])
    n = finite.size
    if not n:
        return math.nan, math.nan, math.nan
    below = int(binom.ppf((1 - level) / 2, n, 0.5))   # the least m with P(B ≤ m) ≥ α/2
    k = below if binom.cdf(below, n, 0.5) > (1 - level) / 2 else below + 1   # so P(B ≤ k − 1) ≤ α/2
    k = max(k, 1)
    return float(np.median(finite)), float(finite[k - 1]), float(finite[n - k])


def draw_distributions(ds: Any, var: str, points: list[dict[str, int]]) -> Any:
    """The figure: the distribution of ``var`` over each chosen point's replicas, a histogram (density) and
    the empirical distribution function; a run without a value (NaN: e.g. not relaxed by t_end) counts in
    the ECDF's denominator, so its curve ends below 1 by the fraction without one."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.6), layout="constrained")
    hist_ax, ecdf_ax = fig.subplots(1, 2)
    samples = [np.asarray(ds[var].isel(p).values, dtype=float).ravel() for p in points]
    complete = [np.asarray(ds["completed"].isel(p).values).ravel() == 1 for p in points]
    samples = [s[c] for s, c in zip(samples, complete, strict=True)]
    finite = np.concatenate([s[np.isfinite(s)] for s in samples]) if samples else np.empty(0)
    integral = np.issubdtype(ds[var].dtype, np.integer)
    if finite.size and integral:
        bins = np.arange(finite.min() - 0.5, finite.max() + 1.5)
    elif finite.size:
        bins = np.histogram_bin_edges(finite, bins="auto")[:81] if finite.min() < finite.max() else 10
    else:
        bins = 10
    units = ds[var].attrs.get("units", "")
    label = var.replace("_", " ") + (f" ({units})" if units not in ("", "1") else "")
    for point, values in zip(points, samples, strict=True):
        where = ", ".join(f"{d} = {ds[d].values[i]:g}" for d, i in point.items() if ds.sizes[d] > 1 or d != "sample")
        median, lo, hi = median_interval(values)
        n, n_value = values.size, int(np.isfinite(values).sum())
        text = (f"{where}: median {median:.4g} [{lo:.4g}, {hi:.4g}]" if n_value else f"{where}: no value")
        text += f", {n_value} of {n} with a value"
        shown = values[np.isfinite(values)]
        if shown.size:
            hist_ax.hist(shown, bins=bins, density=True, histtype="step", linewidth=1.4, label=text)
            ecdf_ax.step(np.sort(shown), np.arange(1, shown.size + 1) / n, where="post", label=where)
        else:
            hist_ax.plot([], [], label=text)
    hist_ax.set_xlabel(label)
    hist_ax.set_ylabel("density (runs with a value)")
    hist_ax.set_title(f"{var} over the replicas (median and its 95 % interval)")
    hist_ax.legend(fontsize=7)
    ecdf_ax.set_xlabel(label)
    ecdf_ax.set_ylabel("fraction of replicas ≤ value")
    ecdf_ax.set_ylim(0, 1.02)
    ecdf_ax.set_title("empirical distribution (runs without a value: the gap below 1)")
    ecdf_ax.legend(fontsize=7)
    return fig


def plot_distributions(store: Path, var: str, at: list[str], out: Path, overwrite: bool = False,
                       dpi: int = 110) -> Path:
    """Draw :func:`draw_distributions` of a sweep store with replicas into ``out``.

    The output path is checked first, then the store (it must have a ``replica`` dimension), ``var`` and
    every --at (ParameterError, nothing drawn).
    """
    out = check_plot_output(Path(out), overwrite)
    if not (isinstance(dpi, int) and 10 <= dpi <= 1200):
        raise ParameterError("dpi", dpi, "an integer 10 … 1200")
    chosen = [parse_at(text) for text in at]
    ds = open_store(Path(store))
    if "replica" not in ds.dims:
        raise ParameterError("store", str(store), "a sweep with replicas for --distribution (a 'replica' "
                             "dimension: 'replicas: N' in its spec)")
    check_variable(ds, var)
    points = select_points(ds, chosen)
    fig = draw_distributions(ds, var, points)
    try:
        fig.savefig(out, dpi=dpi)
    except OSError as err:
        raise ParameterError("out", str(out), f"a writable path ({err.strerror})") from None
    return out
