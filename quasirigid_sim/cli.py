"""Command line: ``quasirigid-sim run | paper | replay | recover | screenshot | sweep | sweep-plot``.

Offline use of the core (and of the telemetry writers); no ROS needed.
Bad input prints one line naming the parameter and its allowed range and
exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from . import __version__
from ._entry import INTERRUPTED
from .core.config import ConfigError, preset_path, read_parameter_file, split_parameters
from .core.outputs import check_output
from .core.parameters import (
    ATOL_RANGE,
    DEFAULT_DT_OUT,
    DEFAULT_T_END,
    EXACT_SOURCE_ROTVEC,
    PRESET_TILT,
    RTOL_RANGE,
    S_NORM_RANGE,
    SIGMA_MIN,
    THERMAL_MODES,
    ParameterError,
    SimParameters,
    finite_number,
    number_text,
    range_text,
)
from .core.relaxed_state import STEP_PER_RATE_DEFAULT, STEP_PER_RATE_LIMIT
from .progress import Progress
from .sweep.spec import SpecError

DEFAULTS = SimParameters()   # every default shown below comes from here
#: share of stochastic steps redone by DOP853 above which `run` says sde_dt is large for the run
FALLBACK_WARNING = 0.01


def _show(values) -> str:
    """A default as the user would type it."""
    values = [float(v) for v in values]
    return " ".join(f"{v:g}" for v in values) if len(set(values)) > 1 else f"{values[0]:g}"


class UsageError(Exception):
    """Bad command line: one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, no usage dump
        raise UsageError(message)


def _axis_arg(name: str, values: list[float] | None) -> Any:
    if values is None:
        return None
    if len(values) not in (1, 3):
        raise ParameterError(name, values, "1 number (isotropic) or 3 numbers (per principal axis)")
    return values[0] if len(values) == 1 else values


def _seed_arg(text: str | None) -> int | None:
    """--seed as an integer (the core checks its range); '1.5' or 'x' is refused naming the parameter."""
    if text is None:
        return None
    try:
        return int(text, 10)
    except ValueError:
        raise ParameterError("seed", text, "an integer in [0, 2^64)") from None


def _vec_arg(name: str, values: list[float] | None) -> Any:
    if values is not None and len(values) != 3:
        raise ParameterError(name, values, "3 numbers")
    return values


def build_parameters(args: argparse.Namespace) -> tuple[SimParameters, dict[str, Any]]:
    """Parameters from ``--config``/``--preset`` overlaid with the flags."""
    values: dict[str, Any] = {}
    source = args.config or args.preset
    if source:
        values = read_parameter_file(preset_path(source))
        split_parameters(values)  # the file must be valid on its own, flags or not
    overrides = {
        "model": args.model,
        "d": _axis_arg("d", args.d),
        "gamma": _axis_arg("gamma", args.gamma),
        "sigma": _axis_arg("sigma", args.sigma),
        "rest_moments": _vec_arg("rest_moments", args.rest_moments),
        "box_sides": _vec_arg("box_sides", args.box_sides),
        "mass": args.mass,
        "angular_momentum": _vec_arg("angular_momentum", args.angular_momentum),
        "initial_rotvec": _vec_arg("initial_rotvec", args.initial_rotvec),
        "rtol": args.rtol,
        "atol": args.atol,
    }
    for key in ("temperature", "thermal", "heat_capacity", "sde_dt"):     # the run command's thermal flags
        overrides[key] = getattr(args, key, None)
    overrides["seed"] = _seed_arg(getattr(args, "seed", None))
    if args.exact_initial_state:
        if args.initial_rotvec is not None:
            raise ParameterError("initial_rotvec", args.initial_rotvec,
                                 "not together with --exact-initial-state")
        overrides["initial_rotvec"] = list(EXACT_SOURCE_ROTVEC)
    for key, value in overrides.items():
        if value is None:
            continue
        if key in ("d", "gamma", "sigma"):
            values.pop(key + "_axes", None)  # a flag beats the file's per-axis form
        if key == "rest_moments":
            values.pop("box_sides", None)
        values[key] = value
    params, _, run = split_parameters(values)
    return params, run


def _add_model_flags(p: argparse.ArgumentParser) -> None:
    """The flags of the model, each help with its default and range from the core."""
    g = p.add_argument_group("model (override the config file)")
    g.add_argument("--config", metavar="FILE.yaml",
                   help="ROS 2 parameter file (/**: ros__parameters: ...), e.g. config/case_e.yaml")
    g.add_argument("--preset", metavar="NAME", help="shipped preset: case_a … case_e (source Fig. 2)")
    g.add_argument("--model", choices=["dissipative", "euler"],
                   help=f"dissipative Euler equations or Euler's rigid limit (default {DEFAULTS.model})")
    g.add_argument("--d", type=float, nargs="+", metavar="D",
                   help=f"orientational diffusion d ≥ 0: D, or D1 D2 D3 per principal axis (default {_show(DEFAULTS.d)})")
    g.add_argument("--gamma", type=float, nargs="+", metavar="G",
                   help=f"dilational friction γ ≥ 0: G or G1 G2 G3 (default {_show(DEFAULTS.gamma)})")
    g.add_argument("--sigma", type=float, nargs="+", metavar="S",
                   help=f"equilibrium covariance Σ ≥ {number_text(SIGMA_MIN)} of the moments: S or S1 S2 S3 "
                        f"(default {_show(DEFAULTS.sigma)})")
    g.add_argument("--rest-moments", type=float, nargs="+", metavar="M",
                   help=f"rest central moments M1 M2 M3 > 0 (default {_show(DEFAULTS.rest_moments)})")
    g.add_argument("--box-sides", type=float, nargs="+", metavar="A",
                   help="rest body as a box with sides A1 A2 A3 (M = m a²/12); overrides --rest-moments")
    g.add_argument("--mass", type=float, help=f"body mass m > 0 (default {DEFAULTS.mass:g})")
    g.add_argument("--angular-momentum", type=float, nargs="+", metavar="S",
                   help=f"angular momentum S, lab frame, 3 numbers, {number_text(S_NORM_RANGE[0])} ≤ |S| ≤ "
                        f"{number_text(S_NORM_RANGE[1])}, or 0 at --temperature > 0 "
                        f"(default {_show(DEFAULTS.angular_momentum)})")
    g.add_argument("--initial-rotvec", type=float, nargs="+", metavar="X",
                   help=f"initial rotation vector Λ(0) X Y Z, body→lab (default and presets: "
                        f"{_show(DEFAULTS.initial_rotvec)}, e₂ tilted {PRESET_TILT:g} rad from S)")
    g.add_argument("--exact-initial-state", action="store_true",
                   help="the source's Λ(0) = (π/2, 0, 0): e₂ exactly on S, an unstable "
                        "equilibrium whose first flip depends on round-off")
    g.add_argument("--rtol", type=float,
                   help=f"relative tolerance in {range_text(*RTOL_RANGE)} (default {DEFAULTS.rtol:g})")
    g.add_argument("--atol", type=float,
                   help=f"absolute tolerance in {range_text(*ATOL_RANGE)} (default {DEFAULTS.atol:g})")


def _add_thermal_flags(p: argparse.ArgumentParser) -> None:
    """The thermal model's flags (docs/physics.md, "Thermal fluctuations"), defaults and ranges from the core."""
    g = p.add_argument_group("thermal fluctuations (k_B = 1; override the config file)")
    g.add_argument("--temperature", type=float, metavar="KT",
                   help=f"temperature T ≥ 0 in the model's energy units (default {DEFAULTS.temperature:g}: the "
                        "deterministic model); adiabatic: T(0)")
    g.add_argument("--thermal", choices=THERMAL_MODES,
                   help=f"a bath at fixed T, or an isolated body that heats while it aligns (default {DEFAULTS.thermal})")
    g.add_argument("--heat-capacity", type=float, metavar="C",
                   help="heat capacity C > 0 of an adiabatic body (thermal energy C T): required with --thermal "
                        "adiabatic, refused without it")
    g.add_argument("--seed", metavar="N", help=f"key of the random streams, an integer in [0, 2^64) "
                   f"(default {DEFAULTS.seed}); the same seed gives the same path; refused without thermal noise")
    g.add_argument("--sde-dt", type=float, metavar="DT",
                   help=f"largest step of the stochastic integrator (default {STEP_PER_RATE_DEFAULT:g}/|λ|max, "
                        f"|λ|max the drift's fastest rate: 0.05 for the presets); refused above "
                        f"{STEP_PER_RATE_LIMIT:g}/|λ|max, and without thermal noise")


def _run_value(values: dict[str, Any], key: str, default: float) -> float:
    """A run key (t_end, dt_out) of a parameter file; the range is checked with the flags' values."""
    return finite_number(key, values.get(key, default), "a finite number > 0")


def _add_run(sub: Any) -> None:
    run = sub.add_parser("run", help="one offline run with a summary", description=(
        "Integrate t = 0..t_end, print the verdict (flipping / relaxed / blew_up), "
        "flip times, relaxation time, final energies and moments."))
    _add_model_flags(run)
    _add_thermal_flags(run)
    run.add_argument("--t-end", type=float, help=f"end time > 0 (default {DEFAULT_T_END:g})")
    run.add_argument("--dt-out", type=float, help=f"sample interval (default {DEFAULT_DT_OUT:g})")
    run.add_argument("--csv", metavar="PATH", help="write the samples: t,qw,qx,qy,qz,M1..3,Pi1..3,"
                     "I1..3,K_rot,K_dil,V_el,E_mech,E_dissipated,T (and E_thermal = C T if adiabatic)")
    run.add_argument("--mcap", metavar="PATH", help="write the node's topics to an MCAP file (ROS 2 CDR)")
    run.add_argument("--overwrite", action="store_true", help="replace an existing --csv / --mcap file "
                     "(default: refuse it)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)


def check_thermal_flags(args: argparse.Namespace, params: SimParameters) -> None:
    """Refuse a thermal flag the run would ignore (ParameterError naming it): --seed and --sde-dt without
    thermal noise, --heat-capacity without --thermal adiabatic."""
    if not params.thermal_noise:
        why = ("only for a run with thermal noise (--temperature > 0 or --thermal adiabatic, on a body that "
               "dissipates: d or gamma > 0, not the rigid model); this run draws no random numbers")
        for name, value in (("seed", None if args.seed is None else params.seed), ("sde_dt", args.sde_dt)):
            if value is not None:
                raise ParameterError(name, value, why)
    if args.heat_capacity is not None and not params.adiabatic:
        raise ParameterError("heat_capacity", args.heat_capacity, "only with --thermal adiabatic (an isothermal "
                             "body is held at T by its bath: its heat capacity plays no part)")


def cmd_run(args: argparse.Namespace) -> int:
    """``quasirigid-sim run``."""
    from .core.run import check_stored_run, simulate

    params, run = build_parameters(args)
    check_thermal_flags(args, params)
    t_end = args.t_end if args.t_end is not None else _run_value(run, "t_end", DEFAULT_T_END)
    dt_out = args.dt_out if args.dt_out is not None else _run_value(run, "dt_out", DEFAULT_DT_OUT)
    check_stored_run(t_end, dt_out)  # validate before starting
    if args.csv and args.mcap and Path(args.csv).resolve() == Path(args.mcap).resolve():
        raise ParameterError("mcap", args.mcap, "a path other than --csv")
    for name in ("csv", "mcap"):
        if getattr(args, name):
            check_output(name, getattr(args, name), args.overwrite)
    bar = Progress(t_end, "time units", enabled=False if args.no_progress else None)
    result = simulate(params, t_end, dt_out, progress=bar.update)
    summary = result.summary()
    if args.csv:
        result.trajectory.write_csv(args.csv, overwrite=args.overwrite)
    if args.mcap:
        from .telemetry.recording import write_trajectory

        write_trajectory(args.mcap, result.trajectory, summary.events, overwrite=args.overwrite)
    print(summary.as_text())
    stats = result.stats
    if params.thermal_noise:
        print(f"solver: {stats.nsteps} stochastic steps of at most sde_dt = {params.sde_step:.4g}, {stats.nfev} "
              f"evaluations, {stats.fallbacks} drifts redone by DOP853 (energy check)")
        if stats.fallbacks > FALLBACK_WARNING * max(stats.nsteps, 1):
            print(f"note: {stats.fallbacks / stats.nsteps:.1%} of the drifts failed the energy check: sde_dt is "
                  "large for this run (each redone drift costs dozens of evaluations); a smaller --sde-dt is cheaper")
    else:
        print(f"solver: {stats.nsteps} steps, {stats.nfev} evaluations")
    if args.csv:
        print(f"wrote {args.csv} ({len(result.trajectory)} rows)")
    if args.mcap:
        print(f"wrote {args.mcap}")
    return 1 if result.blow_up else 0


def _add_paper(sub: Any) -> None:
    paper = sub.add_parser("paper", help="the source's five cases (Fig. 2): figure and table",
                           description="Run the presets case_a … case_e and write fig2.png, "
                           "cases.md and cases.csv.")
    paper.add_argument("--out", default="out/paper", metavar="DIR", help="output folder (default out/paper)")
    paper.add_argument("--t-end", type=float, help="override the presets' end time")
    paper.set_defaults(func=cmd_paper)


def cmd_paper(args: argparse.Namespace) -> int:
    """``quasirigid-sim paper``."""
    from .paper import run_paper

    table = run_paper(Path(args.out), t_end=args.t_end)
    print(table)
    return 0


def _add_replay(sub: Any) -> None:
    replay = sub.add_parser("replay", help="MCAP recording → rerun recording with a blueprint",
                            description="Build a rerun recording of the tumbling body, its principal "
                            "axes and their traces, the curves of Fig. 2 and the temperature from an MCAP file "
                            "written by sim_node, recorder_node or 'run --mcap'. Only messages whose chunk CRC "
                            "verifies are used; exit 1 if damaged chunks had to be left out (the rest is "
                            "written), 2 if nothing is intact.")
    replay.add_argument("mcap", metavar="FILE.mcap")
    replay.add_argument("--rrd", metavar="OUT.rrd", help="write a .rrd file (default FILE.rrd)")
    replay.add_argument("--spawn", action="store_true",
                        help="also show it in a local rerun viewer bound to 127.0.0.1")
    replay.add_argument("--until", type=float, metavar="T", help="only simulation times ≤ T")
    replay.add_argument("--overwrite", action="store_true", help="replace an existing .rrd")
    replay.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    """``quasirigid-sim replay``."""
    import os

    from .telemetry.replay import replay

    if not Path(args.mcap).is_file():
        raise ParameterError("mcap", args.mcap, "an existing MCAP file")
    if args.until is not None and not finite_number("until", args.until, "a finite time ≥ 0") >= 0:
        raise ParameterError("until", args.until, "a finite time ≥ 0")
    if args.spawn and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ParameterError("spawn", True, "a machine with a display (DISPLAY or WAYLAND_DISPLAY set); "
                             "write a .rrd with --rrd and open it where there is one")
    start = time.monotonic()
    out, scan = replay(Path(args.mcap), rrd=Path(args.rrd) if args.rrd else None, spawn=args.spawn,
                       until=args.until, overwrite=args.overwrite)
    headline, *damage = scan.report()
    print(f"read {args.mcap}: {headline}")
    for line in damage:
        print(f"  {line}")
    if out is not None:
        print(f"wrote {out} in {time.monotonic() - start:.2f} s{' (verified messages only)' if damage else ''}")
    return 1 if scan.lost else 0   # 1: messages were left out, the rest written


def _add_recover(sub: Any) -> None:
    recover = sub.add_parser("recover", help="rewrite a recording cut short by a crash as a complete MCAP file",
                             description="Write the verified messages of FILE.mcap (a writer killed "
                             "mid-recording leaves no summary or index; a damaged chunk fails its CRC) to "
                             "OUT.mcap with summary, statistics and chunk indexes, as 'mcap recover' / "
                             "'ros2 bag reindex' do; schemas, channels and metadata are kept. Exit 1 if "
                             "messages had to be left out, 2 if none is intact (nothing written).")
    recover.add_argument("mcap", metavar="FILE.mcap")
    recover.add_argument("out", metavar="OUT.mcap")
    recover.add_argument("--overwrite", action="store_true", help="replace an existing OUT.mcap")
    recover.set_defaults(func=cmd_recover)


def cmd_recover(args: argparse.Namespace) -> int:
    """``quasirigid-sim recover``."""
    from .telemetry.mcap_read import recover

    if not Path(args.mcap).is_file():
        raise ParameterError("mcap", args.mcap, "an existing MCAP file")
    if Path(args.out).resolve() == Path(args.mcap).resolve():
        raise ParameterError("out", args.out, "a path other than the input")
    scan = recover(Path(args.mcap), Path(args.out), overwrite=args.overwrite)
    headline, *damage = scan.report()
    print(f"read {args.mcap}: {headline}")
    for line in damage:
        print(f"  {line}")
    print(f"wrote {args.out}: {scan.messages} {'verified ' if damage else ''}messages on {len(scan.channels)} "
          "channels, with summary and index")
    return 1 if scan.lost else 0   # 1: messages were left out, the rest written


def _add_screenshot(sub: Any) -> None:
    shot = sub.add_parser("screenshot", help="headless PNGs of a .rrd at given simulation times",
                          description="Needs Mesa's Vulkan (scripts/setup_system.sh).")
    shot.add_argument("rrd", metavar="FILE.rrd")
    shot.add_argument("--at", type=float, nargs="+", required=True, metavar="T", help="simulation times")
    shot.add_argument("--out", nargs="+", required=True, metavar="PNG", help="one PNG per time")
    shot.add_argument("--window-size", default="1280x720", help="WIDTHxHEIGHT (default 1280x720)")
    shot.set_defaults(func=cmd_screenshot)


def cmd_screenshot(args: argparse.Namespace) -> int:
    """``quasirigid-sim screenshot``."""
    from .telemetry.screenshot import screenshots

    if len(args.at) != len(args.out):
        raise ParameterError("out", args.out, f"{len(args.at)} paths, one per --at time")
    for path in screenshots(Path(args.rrd), args.at, [Path(o) for o in args.out], args.window_size):
        print(f"wrote {path}")
    return 0


def _add_sweep(sub: Any) -> None:
    sweep = sub.add_parser("sweep", help="a sweep over parameter space into a Zarr store", description=(
        "Run every point of SPEC.yaml (a grid or a random design around a base preset) with the "
        "batched core and write the summaries (verdict, flips, relaxation time, tail rate, final "
        "state, dissipated energies) as an xarray Dataset to RESULTS.zarr, chunk by chunk. "
        "Default: every local core, no Dask; --workers N: a Dask LocalCluster; --scheduler: an "
        "existing Dask cluster."))
    sweep.add_argument("spec", metavar="SPEC.yaml")
    sweep.add_argument("--out", required=True, metavar="RESULTS.zarr", help="Zarr store to write")
    sweep.add_argument("--resume", action="store_true",
                       help="continue RESULTS.zarr after a crash: skip the chunks already stored")
    sweep.add_argument("--workers", type=int, metavar="N", help="start a Dask LocalCluster of N processes")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="use the Dask cluster at tcp://HOST:PORT")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")
    sweep.set_defaults(func=cmd_sweep)


def read_entry_points_once() -> None:
    """Make ``importlib.metadata.entry_points`` read the installed distributions once in this process.

    numba (at its first kernel load), zarr and numcodecs (when imported) each scan every distribution's
    entry points: 30-40 ms a scan with this venv's ~640 distributions, a tenth of a 1-point sweep. The
    sweep command's process installs nothing meanwhile, so one scan serves the three.
    """
    import functools
    import importlib.metadata as metadata

    if getattr(metadata.entry_points, "read_once", False):
        return
    scan = functools.cache(metadata.entry_points)

    def entry_points(**selection: Any) -> Any:
        found = scan()
        return found.select(**selection) if selection else found

    entry_points.read_once = True   # type: ignore[attr-defined]
    entry_points.__wrapped__ = scan.__wrapped__   # type: ignore[attr-defined]
    metadata.entry_points = entry_points


def cmd_sweep(args: argparse.Namespace) -> int:
    """``quasirigid-sim sweep``."""
    read_entry_points_once()
    from .core.batch import default_workers
    from .sweep import SweepInterrupted, SweepStopped, load_spec, run_sweep

    spec = load_spec(args.spec)
    cores = default_workers()
    if args.workers is not None and not 1 <= args.workers <= cores:
        raise ParameterError("workers", args.workers, f"an integer in [1, {cores}]: a LocalCluster runs on this "
                             "machine's cores (for more, start a cluster and pass --scheduler)")
    if args.scheduler is not None and not args.scheduler.strip():
        raise ParameterError("scheduler", args.scheduler, "the address of a running Dask scheduler, tcp://HOST:PORT")
    if args.workers and args.scheduler:
        raise ParameterError("scheduler", args.scheduler, "not together with --workers")
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ParameterError("out", args.out, "a path in an existing directory")
    try:
        figures = run_sweep(spec, out, resume=args.resume, workers=args.workers, scheduler=args.scheduler,
                            progress=False if args.no_progress else None)
        _outcome_decided()   # the store is complete: a Ctrl-C from here on would only turn exit 0 into 130
    except SweepStopped as stop:
        below_bar = "\n" if not args.no_progress and sys.stderr.isatty() else ""   # the bar has no newline yet
        interrupted = isinstance(stop, SweepInterrupted)
        print(f"{below_bar}quasirigid-sim: {'' if interrupted else 'error: '}{stop}", file=sys.stderr)
        return INTERRUPTED if interrupted else 2
    if figures["partial_writes_removed"]:
        print(f"removed {figures['partial_writes_removed']} half-written keys the crashed run left in {out}")
    if figures["coordinates_repaired"]:
        print(f"rewrote {figures['coordinates_repaired']} damaged coordinates of {out}")
    runs = (f"{figures['points']} points" if figures["replicas"] is None else
            f"{figures['points'] // figures['replicas']} points × {figures['replicas']} "
            f"replica{'s' if figures['replicas'] > 1 else ''}")
    print(f"wrote {out}: {runs}, {figures['chunks_run']} chunks run "
          f"in {figures['seconds']:.1f} s")
    return 0


def _add_sweep_plot(sub: Any) -> None:
    splot = sub.add_parser("sweep-plot", help="maps of a sweep, or distributions over its replicas",
                           description="Maps of a variable (--var) and the tail rate over two grid axes with the "
                           "verdicts marked (lines between verdict regions on grids over 20 per axis; with replicas, "
                           "each cell the median over a point's replicas, the verdict the most frequent), and "
                           "fitted tail rates against docs/physics.md's theory, coloured by gamma. Or, with "
                           "--distribution VAR, the histogram and empirical distribution of VAR over the replicas "
                           "of the points chosen by --at.")
    splot.add_argument("store", metavar="RESULTS.zarr")
    splot.add_argument("--x", help="grid axis on the x axis of the maps (e.g. d)")
    splot.add_argument("--y", help="grid axis on the y axis of the maps (e.g. gamma)")
    splot.add_argument("--out", required=True, metavar="PNG",
                       help="image to write (.png, .pdf, .svg, …: matplotlib's formats)")
    splot.add_argument("--overwrite", action="store_true", help="replace an existing image (default: refuse it)")
    splot.add_argument("--log", default=None,
                       help="log axes of the maps: auto (default: the geometrically spaced axes, e.g. logspace), "
                       "x, y, both or none")
    splot.add_argument("--var", default=None,
                       help="scalar variable of the store on the first map (default relaxation_time)")
    splot.add_argument("--distribution", metavar="VAR",
                       help="instead of maps: the distribution of VAR (e.g. relaxation_time, first_flip_time) over "
                       "the replicas of each --at point (a store whose spec has replicas: N)")
    splot.add_argument("--at", action="append", default=[], metavar="NAME=VALUE[,…]",
                       help="with --distribution, one point per --at: a value of each point dimension with more "
                       "than one (the nearest grid value; sample=INDEX for a random design); default: every "
                       "point of a store with a few")
    splot.add_argument("--dpi", type=int, default=110, help="resolution of a raster image (default 110)")
    splot.set_defaults(func=cmd_sweep_plot)


def cmd_sweep_plot(args: argparse.Namespace) -> int:
    """``quasirigid-sim sweep-plot``."""
    if not Path(args.store).is_dir():
        raise ParameterError("store", args.store, "an existing sweep store (RESULTS.zarr)")
    if args.distribution is not None:
        from .sweep.plot import plot_distributions

        for flag in ("x", "y", "log", "var"):
            if getattr(args, flag) is not None:
                raise ParameterError(flag, getattr(args, flag), "not with --distribution (it draws no map)")
        written = plot_distributions(Path(args.store), args.distribution, args.at, Path(args.out),
                                     overwrite=args.overwrite, dpi=args.dpi)
    else:
        from .sweep.plot import plot_sweep

        for flag in ("x", "y"):
            if getattr(args, flag) is None:
                raise ParameterError(flag, None, "a grid axis of the sweep for the maps (or --distribution VAR)")
        if args.at:
            raise ParameterError("at", args.at[0], "only with --distribution")
        written = plot_sweep(Path(args.store), args.x, args.y, Path(args.out), overwrite=args.overwrite,
                             log=args.log or "auto", var=args.var or "relaxation_time", dpi=args.dpi)
    print(f"wrote {written}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    """The ``quasirigid-sim`` argument parser: one builder per subcommand, each naming its command."""
    parser = _Parser(prog="quasirigid-sim", description=(
        "Dissipative Euler equations of a quasi-rigid free body: Dzhanibekov flips "
        "and precession relaxation (de la Torre & Español)."))
    parser.add_argument("--version", action="version", version=__version__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (_add_run, _add_paper, _add_replay, _add_recover, _add_sweep, _add_sweep_plot, _add_screenshot):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = make_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except (UsageError, ParameterError, ConfigError, SpecError) as err:
        print(f"quasirigid-sim: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return INTERRUPTED
    except BrokenPipeError:  # stdout closed early (`| head`): not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


#: set by :func:`run`: this process is the ``quasirigid-sim`` executable (not main() called in-process)
_EXECUTABLE = False


def _outcome_decided() -> None:
    """The command's outcome is decided: in the executable, SIGINT is ignored from here on (a Ctrl-C would
    only print a KeyboardInterrupt traceback, or exit 130 after the result was printed)."""
    if _EXECUTABLE:
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)


def run() -> None:
    """The ``quasirigid-sim`` executable: :func:`main`, then exit with its status.

    Once main has returned, the outcome is decided (and printed): a Ctrl-C during the interpreter's
    exit (joining the executors' threads, Dask's clean-up) would only print a KeyboardInterrupt
    traceback from an atexit hook, so SIGINT is ignored from then on; ``sweep`` ignores it from the
    moment its store is complete, before it prints the result.
    """
    global _EXECUTABLE

    _EXECUTABLE = True
    status = main()
    _outcome_decided()
    sys.exit(status)


if __name__ == "__main__":
    run()
