"""Maps of a sweep: relaxation time and tail rate over two swept parameters, and theory vs fit."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..core.analysis import linear_tail_rate
from ..core.outputs import check_output
from ..core.parameters import ParameterError
from ..core.summary import TailFit, Verdict
from .spec import SpecError, SweepSpec, parse_spec

#: the variables the maps read
PLOTTED = ("relaxation_time", "tail_rate", "verdict", "last_flip_time", "tail_fit", "completed")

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


def plot_sweep(store: Path, x: str, y: str, out: Path, overwrite: bool = False) -> Path:
    """Two maps over (x, y) with the verdict of each point marked, and fitted vs theory rates.

    The output path is checked first, then the store (ParameterError / SpecError, nothing drawn).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = check_plot_output(Path(out), overwrite)
    ds, spec = open_sweep(Path(store), x, y)
    others = [d for d in ds.dims if d not in (x, y, "axis")]
    view = ds.isel({d: 0 for d in others}).transpose(y, x, ...)
    xs, ys = view[x].values, view[y].values
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), constrained_layout=True)
    for ax, name, label in ((axes[0], "relaxation_time", "relaxation time"),
                            (axes[1], "tail_rate", "tail relaxation rate (1/time)")):
        values = view[name].values
        mesh = ax.pcolormesh(np.arange(xs.size), np.arange(ys.size), values, shading="nearest", cmap="viridis")
        fig.colorbar(mesh, ax=ax, label=label)
        verdict = view["verdict"].values
        for v, (marker, colour) in VERDICT_MARKERS.items():
            jj, ii = np.nonzero(verdict == int(v))
            if jj.size:
                ax.scatter(ii, jj, marker=marker, c=colour, s=40, label=v.label, edgecolors="white", linewidths=0.5)
        last = view["last_flip_time"].values
        for j in range(ys.size):
            for i in range(xs.size):
                if np.isfinite(last[j, i]) and verdict[j, i] != int(Verdict.FLIPPING):
                    ax.annotate(f"{last[j, i]:.0f}", (i, j), textcoords="offset points", xytext=(0, 8),
                                ha="center", fontsize=7, color="white")
        ax.set_xticks(np.arange(xs.size), [f"{v:g}" for v in xs])
        ax.set_yticks(np.arange(ys.size), [f"{v:g}" for v in ys])
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(label + (f" ({', '.join(f'{d} = {ds[d].values[0]:g}' for d in others)})" if others else ""))
    axes[0].legend(loc="upper left", fontsize=7, framealpha=0.7)
    fitted = ds["tail_rate"].values.ravel()
    ok = ds["tail_fit"].values.ravel() == int(TailFit.OK)
    ax = axes[2]
    if ok.any():
        theory = theory_rates(ds, spec)
        ax.scatter(theory[ok], fitted[ok], s=18, c="tab:blue")
        top = max(theory[ok].max(), fitted[ok].max()) * 1.1
        ax.plot([0, top], [0, top], "k--", lw=1, label="fit = theory")
        ax.fill_between([0, top], [0, 0.95 * top], [0, 1.05 * top], color="grey", alpha=0.2, label="±5 %")
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.legend(fontsize=8)
    ax.set_xlabel("linear theory (docs/physics.md)")
    ax.set_ylabel("fitted tail rate")
    ax.set_title(f"tail rate: fit vs theory ({int(ok.sum())} points fitted)")
    try:
        fig.savefig(out, dpi=110)
    except OSError as err:
        raise ParameterError("out", str(out), f"a writable path ({err.strerror})") from None
    finally:
        plt.close(fig)
    return out
