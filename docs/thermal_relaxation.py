"""docs/thermal_relaxation.png: relaxation times of case (e) at three temperatures (README, "Thermal fluctuations").

``run_batch`` of BODIES isothermal paths per temperature from the preset start (e₂ 0.01 rad from S),
t_end 300, summaries every 0.1, sde_dt 0.1 (1 % in the presets' means, docs/physics.md), one random
stream per body (seed 0, stream = index). The deterministic run (T = 0) is the dashed line. The
relaxation time is when the precession angle went below max(5°, θ_T(1e-4)) for good (the
summaries' rule at T > 0, docs/physics.md, "Relaxed" and flips at T > 0); θ_T grows with T.

    .venv/bin/python docs/thermal_relaxation.py [BODIES]     # ~1 min of CPU for 3 × 1000 paths
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from quasirigid_sim import SimParameters
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.layout import SUMMARY
from quasirigid_sim.core.summary import Verdict

BODIES = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
TEMPERATURES = (0.001, 0.005, 0.02)
T_END, DT_OUT, STEP = 300.0, 0.1, 0.1
OUT = Path(__file__).with_name("thermal_relaxation.png")


def rows(temperature: float, n: int) -> np.ndarray:
    """Summary rows of n paths of case (e) at ``temperature`` (0: the deterministic run)."""
    params = SimParameters(temperature=temperature, sde_dt=STEP) if temperature > 0 else SimParameters()
    return run_batch(Bodies.from_parameters([params] * n), T_END, DT_OUT)


def main() -> None:
    """Run the three temperatures and the deterministic run, print the numbers, write the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    column = SUMMARY.offset("relaxation_time")
    verdict = SUMMARY.offset("verdict")
    deterministic = float(rows(0.0, 1)[0, column])
    fig, ax = plt.subplots(figsize=(7.0, 3.6), dpi=110)
    bins = np.linspace(0.0, T_END, 61)
    for temperature, colour in zip(TEMPERATURES, ("tab:blue", "tab:orange", "tab:red"), strict=True):
        start = time.process_time()
        out = rows(temperature, BODIES)
        times = out[:, column]
        relaxed = np.isfinite(times)
        labels = [Verdict(int(v)).label for v in out[:, verdict]]
        print(f"T = {temperature:g}: {relaxed.sum()} of {BODIES} relaxed, relaxation time median "
              f"{np.median(times[relaxed]):.1f}, quartiles {np.percentile(times[relaxed], 25):.1f}–"
              f"{np.percentile(times[relaxed], 75):.1f}; verdicts "
              f"{ {k: labels.count(k) for k in sorted(set(labels))} }; {time.process_time() - start:.1f} s CPU")
        ax.hist(times[relaxed], bins=bins, histtype="step", lw=1.6, color=colour,
                label=f"T = {temperature:g} ({relaxed.sum()}/{BODIES} relaxed, median {np.median(times[relaxed]):.0f})")
    print(f"T = 0: relaxation time {deterministic:.1f}")
    ax.axvline(deterministic, color="k", ls="--", lw=1.0, label=f"T = 0 (deterministic): {deterministic:.0f}")
    ax.set_xlabel("relaxation time")
    ax.set_ylabel(f"paths (of {BODIES})")
    ax.set_title("case (e) from the preset start, isothermal: when the precession settled")
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(OUT)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
