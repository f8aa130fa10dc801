"""Is the lane kernels' hot loop vectorized? A census of packed-double instructions in numba's assembly.

    .venv/bin/python scripts/check_vectorized.py [LANES] [--timing]   (default: this CPU's lane count)

numba's ``kernel.inspect_asm(signature)`` gives the machine code of a compiled
specialisation, but code loaded from numba's disk cache cannot be inspected: the
script re-runs itself with an empty, temporary NUMBA_CACHE_DIR and compiles the
DOP853 lane kernels (core/dop853.py, rhs_lanes), the observer's rounds
(core/lanes.py) and the thermal lanes' vector parts (the RK4 drift with its
energy balance, core/thermal.py; the step's normals, Philox and the ziggurat's
rectangles, core/rng.py) for LANES lanes. Per kernel it counts the packed (…pd) arithmetic
per register width (xmm: 2 doubles, ymm: 4, zmm: 8) against the scalar (…sd)
forms, and fails (exit 1) unless every hot kernel has packed multiplies and adds
on ymm or zmm (the rhs and the observer's also packed divisions and square
roots), or if any FMA (vfmadd…) was contracted: bit identity with the
scalar algorithm needs a·b + c rounded twice. The …sd that remain are the scalar
remainder loops and the per-lane parts.

The census shows that packed code exists, not that S lanes enter it: ``--timing``
prints the time per lane of a compiled loop of rhs_lanes calls at S/2, S and 2S,
with the lane count L a runtime value as the drivers pass it (here 7.2-7.6 ns
per lane at 4, 8 and 16 lanes). With L a compile-time constant (``len(tag)``)
LLVM unrolls the lane loop fully and does not vectorize it below 16 lanes
(22.8 ns per lane at 4 and 8, 7.5 at 16): the rhs_lanes docstring's warning.

LLVM's tuning for AVX-512 CPUs (e.g. "rocketlake") prefers 256-bit vectors; to see
zmm, set NUMBA_CPU_FEATURES to the host's features plus ",-prefer-256-bit".
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections import Counter

ARITH = ("vmulpd", "vaddpd", "vsubpd", "vdivpd", "vsqrtpd", "vmulsd", "vaddsd", "vsubsd", "vdivsd", "vsqrtsd",
         "vpmuludq")
#: kernel: packed operations it must have on ymm or zmm
HOT = {
    "rhs_lanes": ("vmulpd", "vaddpd", "vdivpd", "vsqrtpd"),
    "stages": ("vmulpd", "vaddpd", "vdivpd"),
    "error_norms": ("vmulpd", "vaddpd", "vdivpd"),
    "dense_prepare": ("vmulpd", "vaddpd"),
    "dense_eval": ("vmulpd", "vaddpd"),
    "dense_eval_points": ("vmulpd", "vaddpd"),
    "accept": ("vdivpd",),
    # the observer's per-sample arithmetic (summary.sample_geometry) over a round's lanes / a lane's samples
    "_observe_round": ("vmulpd", "vdivpd", "vsqrtpd"),
    "_observe_points": ("vmulpd", "vdivpd", "vsqrtpd"),
    # the thermal lanes: RK4 over rhs_lanes and the energy balance; Philox's 32 × 32-bit products, the rectangles
    "_drift_lanes": ("vmulpd", "vaddpd", "vdivpd", "vsqrtpd"),
    "lane_normals": ("vpmuludq", "vmulpd"),
}


def census(asm: str) -> Counter:
    """Arithmetic instructions by mnemonic and register width, and FMAs."""
    counts: Counter = Counter()
    for line in asm.splitlines():
        parts = line.split(None, 1)
        if not parts:
            continue
        op, rest = parts[0], parts[1] if len(parts) > 1 else ""
        if op in ARITH:
            width = "zmm" if "zmm" in rest else "ymm" if "ymm" in rest else "xmm"
            counts[f"{op} {width}"] += 1
        if op.startswith(("vfmadd", "vfmsub", "vfnmadd", "vfnmsub")):
            counts["fma"] += 1
    return counts


def compile_kernels(lanes: int) -> dict:
    """Call every hot kernel once on a workspace of ``lanes`` lanes; {name: kernel}."""
    import numpy as np

    from quasirigid_sim import SimParameters
    from quasirigid_sim.core import dop853, rng, thermal
    from quasirigid_sim.core import lanes as lane_kernels
    from quasirigid_sim.core.equations import initial_state, pack_parameters, rhs_lanes
    from quasirigid_sim.core.lanes import AUX_TERMS, N_OBSERVED, Lanes
    from quasirigid_sim.core.summary import N_TERMS, DetectorSettings

    w = Lanes(lanes).work
    S, L = lanes, lanes
    params = SimParameters()
    for lane in range(S):
        w.y[lane::S] = initial_state(params)
        w.p[lane::S] = pack_parameters(params)
    w.hm[:] = 0.01
    w.rtm[:] = params.rtol
    w.atm[:] = params.atol
    w.accepted[:] = 1
    rhs_lanes(w.tag, L, w.y, w.p, w.K[0])
    dop853.stages(w.tag, L, w.y, w.hm, w.p, w.K, w.arg, w.y_new)
    dop853.error_norms(w.tag, L, w.y, w.y_new, w.K, w.rtm, w.atm, w.e5, w.e3, w.h_abs, w.err)
    dop853.dense_prepare(w.tag, L, w.y, w.y_new, w.hm, w.p, w.K, w.F, w.arg, N_OBSERVED)
    dop853.dense_eval(w.tag, L, w.F, w.y, w.xm, w.sample, N_OBSERVED)
    dop853.dense_eval_points(w.tag, w.F, w.y, 0, np.linspace(0.0, 1.0, S), S, w.sample, N_OBSERVED)
    dop853.accept(w.tag, L, w.y, w.y_new, w.K, w.accepted, w.aux[:S])
    g, terms = DetectorSettings().as_array(), w.aux[AUX_TERMS * S:(AUX_TERMS + N_TERMS) * S]
    w.due[:] = 1
    lane_kernels._observe_round(w.tag, L, w.o, w.ts, w.sample, w.p, w.s_norm, g, w.due, 0.5, terms)
    lane_kernels._observe_points(w.tag, w.o, 0, w.ts, S, w.sample, w.p, 1.0, g, 0.5, terms)
    lf = np.ones((thermal.N_LANE_FLOATS, S))
    thermal._drift_lanes(w.tag, L, w.y, w.p, np.full(S, 0.01), w.K[:5], lf)
    first, last = np.zeros(S, np.int64), np.full(S, rng.SLOTS_PER_STEP, np.int64)
    rng.lane_normals(w.tag, L, np.zeros(4 * S, np.uint64), np.arange(S), first, last, w.aux[:rng.SLOTS_PER_STEP * S],
                     np.zeros(rng.SLOTS_PER_STEP * S))
    homes = {"rhs_lanes": rhs_lanes, "_observe_round": lane_kernels._observe_round,
             "_observe_points": lane_kernels._observe_points, "_drift_lanes": thermal._drift_lanes,
             "lane_normals": rng.lane_normals}
    return {name: homes.get(name) or getattr(dop853, name) for name in HOT}


def rhs_timing(lanes: int) -> None:
    """Nanoseconds per lane of rhs_lanes at S/2, S and 2S lanes (CPU time of a compiled loop, best of 5): whether
    the lanes enter its vector loop."""
    import time

    import numba
    import numpy as np

    from quasirigid_sim import SimParameters
    from quasirigid_sim.core.equations import initial_state, pack_parameters, rhs_lanes
    from quasirigid_sim.core.layout import N_STATE

    @numba.njit
    def calls(n, tag, y, p, out):
        lanes = y.size // N_STATE      # a runtime trip count, as the drivers pass it (equations.rhs_lanes)
        for _ in range(n):
            rhs_lanes(tag, lanes, y, p, out)

    params = SimParameters()
    for count in sorted({max(1, lanes // 2), lanes, 2 * lanes}):
        tag = (0,) * count
        y = np.repeat(initial_state(params)[:, None], count, axis=1).ravel()
        p = np.repeat(pack_parameters(params)[:, None], count, axis=1).ravel()
        out = np.empty(N_STATE * count)
        calls(1, tag, y, p, out)
        best = np.inf
        for _ in range(5):
            t0 = time.process_time()
            calls(100_000, tag, y, p, out)
            best = min(best, (time.process_time() - t0) / 100_000)
        print(f"  rhs_lanes at S = {count:2d}: {best / count * 1e9:6.1f} ns per lane")


def main() -> int:
    """Compile, count, print; 0 if vectorized without FMA."""
    from quasirigid_sim.core.lanes import lane_count

    timing = "--timing" in sys.argv
    args = [a for a in sys.argv[1:] if a != "--timing"]
    lanes = int(args[0]) if args else lane_count()
    kernels = compile_kernels(lanes)
    features = os.environ.get("NUMBA_CPU_FEATURES")
    print(f"lanes S = {lanes}; NUMBA_CPU_FEATURES {'= ' + features if features else 'not set (host)'}")
    ok = True
    for name, needed in HOT.items():
        fn = kernels[name]
        counts = sum((census(fn.inspect_asm(sig)) for sig in fn.signatures), Counter())
        packed = {k: v for k, v in sorted(counts.items()) if "pd " in k or k.startswith("vpmuludq")}
        scalar = sum(v for k, v in counts.items() if "sd " in k)
        missing = [op for op in needed if counts[f"{op} ymm"] + counts[f"{op} zmm"] == 0]
        ok &= not missing and counts["fma"] == 0
        print(f"  {name:18s} packed {packed}; scalar …sd {scalar}; fma {counts['fma']}"
              + (f"   MISSING packed {missing}" if missing else ""))
    print("VECTORIZED, no FMA" if ok else "NOT VECTORIZED (or FMA contracted)")
    if timing:
        rhs_timing(lanes)
    return 0 if ok else 1


if __name__ == "__main__":
    if "QUASIRIGID_ASM_CHILD" in os.environ:
        sys.exit(main())
    with tempfile.TemporaryDirectory(prefix="quasirigid_asm_") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, QUASIRIGID_ASM_CHILD="1")
        sys.exit(subprocess.run([sys.executable, __file__, *sys.argv[1:]], env=env).returncode)
