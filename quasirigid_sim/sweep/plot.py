"""Maps of a sweep: a variable and the tail rate over two swept parameters, and the fitted tail rate vs theory.

Grid axes spaced geometrically (``logspace``) are drawn on log axes, others on linear ones, with
matplotlib's locators; each point is a cell of ``pcolormesh`` on the cell edges (midpoints, geometric on a
log axis). Verdicts are markers on grids of at most MAX_MARKERS per axis, else the lines between verdict
regions. The third panel plots the fitted rate against ``tail_rate_theory`` (docs/physics.md, "Tail rate of
a lightly damped shape") where it applies and against the linear theory where it is flagged, coloured by γ.
"""

from __future__ import annotations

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
    """The linear theory's tail rate at every point of a sweep Dataset (flattened, C order)."""
    spec = spec or stored_spec(ds)
    return np.array([linear_tail_rate(spec.parameters(i)) for i in range(spec.size)])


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


def open_sweep(store: Path, x: str, y: str) -> tuple[Any, SweepSpec]:
    """The Dataset of a sweep store (loaded) and its spec, checked for a map over (x, y)."""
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
    grid = [d for d in ds.dims if d != "axis"]
    for name, key in ((x, "x"), (y, "y")):
        if name not in grid:
            raise SpecError(key, "a grid dimension of the sweep: " + ", ".join(grid), name)
    if x == y:
        raise SpecError("y", f"a grid dimension other than --x {x}: " + ", ".join(d for d in grid if d != x), y)
    if not int(ds["completed"].sum()):
        raise ParameterError("store", str(store), f"a store with computed points (no computed points: 0 of "
                             f"{spec.size} completed; run the sweep, or --resume it)")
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
    """The store's numeric variables with one number per grid point (what --var may name)."""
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
    """γ (mean over the axes) of every point, flattened (C order), from the spec."""
    return np.array([float(np.mean(getattr(spec.parameters(i), name))) for i in range(spec.size)])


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


def draw_sweep(ds: Any, spec: SweepSpec, x: str, y: str, var: str = "relaxation_time",
               log: tuple[bool, bool] = (False, False)) -> Any:
    """The figure: maps of ``var`` and the tail rate over (x, y) with the verdicts, and fit vs theory."""
    from matplotlib.figure import Figure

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
        ax.set_title(label + (f" ({', '.join(f'{d} = {ds[d].values[0]:g}' for d in others)})" if others else ""))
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
