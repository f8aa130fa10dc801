"""What stochastic step the presets need for 1 % error in the means (docs/physics.md, issue 14).

Cases (c), (d), (e) from their start (e₂ along S, tilt 0.01), t = 0..300, on PATHS coupled paths per
case and T: the same Brownian path at h = 0.025, 0.05, 0.1 and at the reference 0.0125 (a coarse
step's increments are sums of fine ones). The error of a mean is max over t of |⟨f⟩_h − ⟨f⟩_ref|
relative to max_t |⟨f⟩_ref|, for f = |e₁·Ŝ|, K_rot, K_dil: in the transient t ≤ 40, where the
coupled paths stay close and the error is resolved, its largest value ± se; after it, where the flips
have decoupled the paths, the bound max_t (|error| + 3 se) (the noise of PATHS paths). The energy
check is on, as in every run; the share of drifts it redoes at each h is printed from run_batch.

    .venv/bin/python benchmarks/thermal_dt_table.py [PATHS]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from quasirigid_sim import SimParameters
from quasirigid_sim.core import rng, sde
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.equations import derived, initial_state, pack_parameters
from quasirigid_sim.core.layout import D_K_DIL, D_K_ROT, D_S_BODY_0, N_STATE, N_THERMAL_STATE, SUMMARY
from quasirigid_sim.core.thermal import start_state

PATHS = 400
T_END, EVERY = 300.0, 2.0
H_REF = 0.0125
STEPS = (0.025, 0.05, 0.1)
CASES = {"c": dict(d=0.0, gamma=0.05), "d": dict(d=0.1, gamma=0.0), "e": dict(d=0.1, gamma=0.05)}
NAMES = ("|e1.S|", "K_rot", "K_dil")
#: the transient window in which the coupled paths stay close (the flips amplify their distance later)
TRANSIENT = 40.0


def observables(params: SimParameters, p: np.ndarray, xis: np.ndarray, h: float) -> np.ndarray:
    """(t samples, 3) of |e₁·Ŝ|, K_rot, K_dil on one path at step h."""
    x = np.empty(N_THERMAL_STATE)
    start_state(initial_state(params), p, x)
    out = np.empty((int(round(T_END / EVERY)) + 1, N_THERMAL_STATE))
    status = sde.advance_with_normals(x, p.copy(), h, np.ascontiguousarray(xis), int(round(EVERY / h)),
                                      params.rtol, params.atol, out)
    if status != 0:
        out[:] = np.nan
    d = derived(np.ascontiguousarray(out[:, :N_STATE]), p)
    return np.column_stack([np.abs(d[:, D_S_BODY_0]) / np.linalg.norm(params.angular_momentum),
                            d[:, D_K_ROT], d[:, D_K_DIL]])


def row(case: str, temperature: float) -> None:
    params = SimParameters(temperature=temperature, sde_dt=max(STEPS), **CASES[case])
    p = pack_parameters(params)
    steps = int(round(T_END / H_REF))
    n_t = int(round(T_END / EVERY)) + 1
    ref_sum = np.zeros((n_t, 3))
    diff_sum = {h: np.zeros((n_t, 3)) for h in STEPS}
    diff_sq = {h: np.zeros((n_t, 3)) for h in STEPS}
    start = time.process_time()
    for path in range(PATHS):
        xis = rng.normal_table(rng.stream_key(121, path), 0, steps, 12)
        ref = observables(params, p, xis, H_REF)
        ref_sum += ref
        h = H_REF
        while h < max(STEPS) - 1e-12:
            xis = sde.coarse_normals(xis)
            h *= 2
            if round(h, 6) in STEPS:
                delta = observables(params, p, xis, round(h, 6)) - ref
                diff_sum[round(h, 6)] += delta
                diff_sq[round(h, 6)] += delta**2
    ref_mean = ref_sum / PATHS
    line = f"case ({case}) T = {temperature}: "
    early = np.arange(n_t) * EVERY <= TRANSIENT
    for h in STEPS:
        mean = diff_sum[h] / PATHS
        se = np.sqrt(np.maximum(diff_sq[h] / PATHS - mean**2, 0.0) / (PATHS - 1))
        parts = []
        for j, name in enumerate(NAMES):
            scale = np.max(np.abs(ref_mean[:, j]))
            k = int(np.argmax(np.where(early, np.abs(mean[:, j]), -1.0)))
            bound = np.max((np.abs(mean[:, j]) + 3 * se[:, j])[~early]) / scale
            parts.append(f"{name} {abs(mean[k, j]) / scale:.2%} ± {se[k, j] / scale:.2%} (t = {k * EVERY:g}), "
                         f"< {bound:.1%} later")
        rows = run_batch(Bodies.from_parameters([params.replace(sde_dt=h)] * 16), T_END, 1.0)
        redone = rows[:, SUMMARY.offset("drift_fallbacks")].sum() / rows[:, SUMMARY.offset("steps")].sum()
        line += f"\n   h = {h}: " + ", ".join(parts) + f"; drifts redone {redone:.1e}"
    print(line + f"\n   ({PATHS} coupled paths, {time.process_time() - start:.0f} s CPU)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="?", type=int, default=PATHS, help=f"coupled paths per case (default {PATHS})")
    PATHS = parser.parse_args().paths
    if PATHS < 1:
        parser.error(f"argument paths: an integer ≥ 1, not {PATHS}")
    for case in CASES:
        for temperature in (0.01, 0.05):
            row(case, temperature)
            sys.stdout.flush()
