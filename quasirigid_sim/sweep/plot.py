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
import warnings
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
    return np.array([linear_tail_rate(spec.point_parameters(i)) for i in range(spec.points)])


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
    if len(grid) < 2:
        raise ParameterError("store", str(store), "a sweep with two grid dimensions for the maps (this one has "
                             + ", ".join(grid) + ("; --distribution VAR draws its replicas)" if "replica" in ds.dims
                                                  else ")"))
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


def check_variable(ds: Any, var: str, name: str = "var") -> str:
    """``var`` if it is a scalar variable of the store, else ParameterError naming ``name`` (the flag)."""
    allowed = scalar_variables(ds)
    if var not in allowed:
        why = "missing" if var not in ds.variables else "not a scalar per point"
        raise ParameterError(name, var, f"a scalar variable of the store ({why}): " + ", ".join(allowed))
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
    return np.array([float(np.mean(getattr(spec.point_parameters(i), name))) for i in range(spec.points)])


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


def is_censored(ds: Any, var: str) -> bool:
    """True for a time (units ``time``: first_flip_time, relaxation_time, …): there NaN means the event had
    not happened by t_end, a run censored at t_end, so it counts as later than every value (+∞), not as
    missing."""
    return ds[var].attrs.get("units") == "time"


def _mode(values: np.ndarray) -> np.ndarray:
    """The most frequent value along the last axis (of equally frequent ones, the smallest), vectorized:
    sort each row, and the run of equal values that reaches the greatest length first wins."""
    ordered = np.sort(values, axis=-1)
    flat = ordered.reshape(-1, ordered.shape[-1])
    position = np.arange(flat.shape[1])
    starts = np.ones(flat.shape, dtype=bool)
    starts[:, 1:] = flat[:, 1:] != flat[:, :-1]
    length = position - np.maximum.accumulate(np.where(starts, position, 0), axis=1) + 1
    best = np.argmax(length, axis=1)
    return flat[np.arange(flat.shape[0]), best].reshape(ordered.shape[:-1])


def _censored(values: np.ndarray) -> np.ndarray:
    """A censored time's values: NaN (not by t_end) as +∞, later than every value."""
    return np.where(np.isnan(values), np.inf, values)


def _censored_median(values: np.ndarray) -> np.ndarray:
    """The median along the last axis with NaN as +∞ (a censored time); NaN where it is +∞ (more than half
    the replicas without the event by t_end), as a map draws a run that never relaxed."""
    median = np.median(_censored(values), axis=-1)
    return np.where(np.isinf(median), np.nan, median)


def over_replicas(ds: Any, names: list[str] | None = None) -> Any:
    """``ds`` with its ``replica`` dimension reduced, what the maps draw, for the variables ``names`` (all
    if None): the median of a float variable (a time's NaN, not by t_end, counted as later than every
    value; other floats over the replicas with a value), the most frequent value of an integer one
    (verdict, the flags; of equally frequent ones, the smallest code), ``completed`` where every replica
    is. A Dataset without replicas is returned as it is; one replica is selected, not reduced."""
    if "replica" not in ds.dims:
        return ds
    if ds.sizes["replica"] == 1:
        return ds.isel(replica=0, drop=True)
    import xarray as xr

    reduced = {}
    for name in names or list(ds.data_vars):
        var = ds[name]
        if "replica" not in var.dims:
            reduced[name] = var
            continue
        if name == "completed":
            reduced[name] = var.min("replica")
        else:
            core = (_censored_median if is_censored(ds, name) else
                    (lambda v: np.nanmedian(v, axis=-1)) if np.issubdtype(var.dtype, np.floating) else _mode)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN points: NaN, as intended
                reduced[name] = xr.apply_ufunc(core, var, input_core_dims=[["replica"]])
        reduced[name].attrs = var.attrs
    return xr.Dataset(reduced, coords={k: v for k, v in ds.coords.items() if "replica" not in v.dims},
                      attrs=ds.attrs)


def draw_sweep(ds: Any, spec: SweepSpec, x: str, y: str, var: str = "relaxation_time",
               log: tuple[bool, bool] = (False, False)) -> Any:
    """The figure: maps of ``var`` and the tail rate over (x, y) with the verdicts, and fit vs theory.

    With replicas, each cell is the median over a point's replicas (:func:`over_replicas`)."""
    from matplotlib.figure import Figure

    replicas = ds.sizes.get("replica")
    drawn = sorted({var, "tail_rate", "verdict", "last_flip_time", "completed", "tail_fit", "tail_rate_theory",
                    "tail_theory"} & set(ds.data_vars))
    ds = over_replicas(ds, drawn)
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
#: the most histogram bins (over the whole range of the values)
MAX_BINS = 80
#: an --at value within this share of an axis's extent beyond its ends is its end (6 digits, as :g prints)
AT_TOLERANCE = 5e-6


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


def _index_of(ds: Any, dim: str, value: float) -> int:
    """The index along ``dim`` of an --at value: a sample by its index, a grid value nearest the one given
    within the axis's extent (its ends as printed: AT_TOLERANCE); ParameterError naming 'at'."""
    if dim == "sample":
        if not (value.is_integer() and 0 <= value < ds.sizes[dim]):
            raise ParameterError("at", f"sample={value:g}", f"an integer sample index in [0, {ds.sizes[dim] - 1}]")
        return int(value)
    values = np.asarray(ds[dim].values, dtype=float)
    lo, hi = values.min(), values.max()
    span = AT_TOLERANCE * max(abs(lo), abs(hi), hi - lo)
    if not lo - span <= value <= hi + span:
        raise ParameterError("at", f"{dim}={value!r}", f"a value of {dim} within [{float(lo)!r}, {float(hi)!r}] "
                             "(the store's)")
    return int(np.argmin(np.abs(values - value)))


def select_points(ds: Any, chosen: list[dict[str, float]]) -> list[dict[str, int]]:
    """The index of each chosen point along the store's point dimensions (:func:`_index_of`; a dimension of
    one value may be left out); every point, if none is chosen and the store has at most
    MAX_DEFAULT_POINTS. ParameterError naming 'at'."""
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
        selected.append({d: _index_of(ds, d, given[d]) if d in given else 0 for d in dims})
    return selected


def median_interval(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float, float]:
    """The median of ``values`` and its distribution-free confidence interval [x₍ₖ₎, x₍ₙ₋ₖ₊₁₎], with the
    interval's exact coverage.

    It holds the true median when k ≤ B ≤ n − k for B ~ binomial(n, ½) (the values below it), so k is
    the largest with 2 P(B ≤ k − 1) ≤ 1 − level; where no k reaches the level (n < 6 at 95 %), k = 1, the
    whole range, with its lower coverage. NaN values count as +∞ (a censored time: pass finite values
    only for another variable), so the median and the upper end may be +∞. All NaN for no values.
    """
    from scipy.stats import binom

    ordered = np.sort(_censored(values))
    n = ordered.size
    if not n:
        return math.nan, math.nan, math.nan, math.nan
    below = int(binom.ppf((1 - level) / 2, n, 0.5))   # the least m with P(B ≤ m) ≥ α/2
    k = max(1, below if binom.cdf(below, n, 0.5) > (1 - level) / 2 else below + 1)   # P(B ≤ k − 1) ≤ α/2
    coverage = 1.0 - 2.0 * float(binom.cdf(k - 1, n, 0.5))
    return float(np.median(ordered)), float(ordered[k - 1]), float(ordered[n - k]), coverage


def _point_label(ds: Any, point: dict[str, int]) -> str:
    """A point's coordinates: its grid values, or a sample's index and design values."""
    parts = []
    for dim, i in point.items():
        if dim == "sample":
            design = [name for name, c in ds.coords.items() if c.dims == ("sample",) and name != "sample"]
            parts.append(f"sample {i}" + "".join(f", {n} = {float(ds[n].values[i]):.4g}" for n in design))
        elif ds.sizes[dim] > 1:
            parts.append(f"{dim} = {float(ds[dim].values[i]):g}")
    return ", ".join(parts) or "the point"


def _interval_text(values: np.ndarray, censored: bool, t_end: float) -> str:
    median, lo, hi, coverage = median_interval(values if censored else values[np.isfinite(values)])

    def shown(v: float) -> str:
        return f"> t_end = {t_end:g}" if math.isinf(v) else f"{v:.4g}"

    if math.isnan(median):
        return "no value"
    level = "95 %" if coverage >= 0.95 else f"only {coverage:.1%}: too few replicas for 95 %"
    return f"median {shown(median)} [{shown(lo)}, {shown(hi)}] ({level})"


def draw_distributions(ds: Any, var: str, points: list[dict[str, int]]) -> Any:
    """The figure: the distribution of ``var`` over each chosen point's (computed) replicas, a histogram
    (density of the runs with a value, bins over the whole range) and the empirical distribution function.

    A time's NaN (not by t_end) is censored: it counts in the ECDF's denominator, so that curve ends below
    1 by the fraction without a value, and in the median as later than every value (``> t_end`` where
    more than half are). Another variable's NaN is left out of both.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.6), layout="constrained")
    hist_ax, ecdf_ax = fig.subplots(1, 2)
    censored = is_censored(ds, var)
    t_end = float(ds.attrs.get("t_end", math.nan))
    samples = []
    for point in points:
        values = np.asarray(ds[var].isel(point).values, dtype=float).ravel()
        done = np.asarray(ds["completed"].isel(point).values).ravel() == 1
        samples.append(values[done])
    finite = np.concatenate([v[np.isfinite(v)] for v in samples])
    if finite.size and np.issubdtype(ds[var].dtype, np.integer):
        bins: Any = np.arange(finite.min() - 0.5, finite.max() + 1.5)
        if bins.size > MAX_BINS + 1:
            bins = np.histogram_bin_edges(finite, bins=MAX_BINS)
    elif finite.size and finite.min() < finite.max():
        auto = np.histogram_bin_edges(finite, bins="auto").size - 1
        bins = np.histogram_bin_edges(finite, bins=min(auto, MAX_BINS))
    else:
        bins = 10
    units = ds[var].attrs.get("units", "")
    label = var.replace("_", " ") + (f" ({units})" if units not in ("", "1") else "")
    for point, values in zip(points, samples, strict=True):
        where = _point_label(ds, point)
        counted = values if censored else values[np.isfinite(values)]
        shown = np.sort(values[np.isfinite(values)])
        text = f"{where}: {_interval_text(values, censored, t_end)}, {shown.size} of {values.size} with a value"
        if shown.size:
            hist_ax.hist(shown, bins=bins, density=True, histtype="step", linewidth=1.4, label=text)
            fraction = np.arange(1, shown.size + 1) / counted.size
            ecdf_ax.step(np.concatenate([[shown[0]], shown]), np.concatenate([[0.0], fraction]), where="post",
                         label=where)
        else:
            hist_ax.plot([], [], " ", label=text)
    hist_ax.set_xlabel(label)
    hist_ax.set_ylabel("density (runs with a value)")
    hist_ax.set_title(f"{var} over the replicas (median and its interval)")
    hist_ax.legend(fontsize=7)
    ecdf_ax.set_xlabel(label)
    ecdf_ax.set_ylabel("fraction of replicas ≤ value")
    ecdf_ax.set_ylim(0, 1.02)
    ecdf_ax.set_title("empirical distribution" + ("\n(runs without a value by t_end: the gap below 1)" if censored
                                                   else "\n(of the runs with a value)"), fontsize=10)
    if ecdf_ax.get_legend_handles_labels()[0]:
        ecdf_ax.legend(fontsize=7)
    return fig


def plot_distributions(store: Path, var: str, at: list[str], out: Path, overwrite: bool = False,
                       dpi: int = 110) -> Path:
    """Draw :func:`draw_distributions` of a sweep store with replicas into ``out``.

    The output path is checked first, then the store (it must have a ``replica`` dimension), ``var``
    (ParameterError naming 'distribution') and every --at (naming 'at'); nothing is drawn before.
    """
    out = check_plot_output(Path(out), overwrite)
    if not (isinstance(dpi, int) and 10 <= dpi <= 1200):
        raise ParameterError("dpi", dpi, "an integer 10 … 1200")
    chosen = [parse_at(text) for text in at]
    ds = open_store(Path(store))
    if "replica" not in ds.dims:
        raise ParameterError("store", str(store), "a sweep with replicas for --distribution (a 'replica' "
                             "dimension: 'replicas: N' in its spec)")
    check_variable(ds, var, "distribution")
    if var == "completed" or "flag_values" in ds[var].attrs:
        allowed = [n for n in scalar_variables(ds) if n != "completed" and "flag_values" not in ds[n].attrs]
        raise ParameterError("distribution", var, "a variable with values to histogram, not a flag (draw the "
                             "verdicts on the maps): " + ", ".join(allowed))
    points = select_points(ds, chosen)
    fig = draw_distributions(ds, var, points)
    try:
        fig.savefig(out, dpi=dpi)
    except OSError as err:
        raise ParameterError("out", str(out), f"a writable path ({err.strerror})") from None
    return out
