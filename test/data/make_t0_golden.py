"""Golden outputs of the deterministic model, written once from main at f7f864d (before issue 14).

test_thermal_t0.py holds every later version to these numbers at T = 0, bit for bit:
summary rows of points that reach every verdict (run_batch), sampled runs (simulate,
the five cases) and the node's path (Integrator: ticks with runtime parameter changes).
Run from the repository root: ``.venv/bin/python test/data/make_t0_golden.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from quasirigid_sim import Integrator, SimParameters, simulate
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.layout import SUMMARY

HERE = Path(__file__).resolve().parent
CASES = {"a": dict(model="euler", d=0.0, gamma=0.0), "b": dict(d=0.0, gamma=0.0), "c": dict(d=0.0, gamma=0.05),
         "d": dict(d=0.1, gamma=0.0), "e": dict(d=0.1, gamma=0.05)}


def _random_points(rng: np.random.Generator, n: int) -> list[dict]:
    out = []
    for k in range(n):
        sides = rng.uniform(0.5, 4.0, 3)
        out.append(SimParameters(
            model="euler" if k % 9 == 0 else "dissipative",
            d=rng.uniform(0, 0.4, 3), gamma=rng.uniform(0, 0.5, 3), sigma=rng.uniform(0.01, 0.3, 3),
            rest_moments=np.sort(sides ** 2 / 12.0)[::-1] if k % 3 == 0 else [1 / 16, 1 / 4, 1.0],
            angular_momentum=rng.normal(size=3) * rng.uniform(1.0, 6.0),
            initial_rotvec=rng.normal(size=3) * rng.uniform(0.0, 3.0),
        ).as_mapping())
    return out


#: (name, parameters, t_end, max_steps): one group of points per run_batch call
VERDICT_POINTS = [
    ("flipping", dict(d=0.0, gamma=0.0), 300.0, 1_000_000),
    ("relaxed", {}, 300.0, 1_000_000),
    ("precessing", dict(d=0.0, gamma=0.5), 300.0, 1_000_000),
    ("intermediate", dict(initial_rotvec=[np.pi / 2, 0, 0]), 30.0, 1_000_000),
    ("minor_axis", dict(model="euler", initial_rotvec=[0.05, 0, 0]), 50.0, 1_000_000),
    ("blew_up", dict(angular_momentum=[0, 0, 1e100]), 1.0, 1_000_000),
    ("unfinished", {}, 300.0, 50),
]


def node_ticks() -> dict[str, np.ndarray]:
    """The node's path: ticks of 10–30 ms with d, gamma, sigma changed between them, then one sampled
    advance: the states and times after each tick, the work counters, the samples."""
    integ = Integrator(SimParameters())
    states, times = [], []
    for tick in range(600):
        if tick == 150:
            integ.set_parameters(integ.params.replace(d=0.3))
        if tick == 300:
            integ.set_parameters(integ.params.replace(gamma=[0.01, 0.2, 0.05]))
        if tick == 450:
            integ.set_parameters(integ.params.replace(sigma=0.05))
        integ.advance(integ.t + 0.01 * (1 + tick % 3))
        states.append(integ.y.copy())
        times.append(integ.t)
    return {"y": np.array(states), "t": np.array(times), "stats": np.array([integ.stats.nsteps, integ.stats.nfev]),
            "sampled": integ.advance(integ.t + 5.0, integ.t + np.linspace(0.0, 5.0, 41))}


def main() -> None:
    meta: dict = {"fields": [f.name for f in SUMMARY.fields], "widths": [f.width for f in SUMMARY.fields]}
    arrays: dict[str, np.ndarray] = {}
    # summary rows: random points (t_end 40) and one point per verdict
    random_points = _random_points(np.random.default_rng(1414), 36)
    meta["random_points"] = random_points
    arrays["rows_random"] = run_batch(Bodies.from_parameters([SimParameters.from_mapping(m)
                                                              for m in random_points]), 40.0, 0.05)
    meta["verdict_points"] = []
    for name, values, t_end, max_steps in VERDICT_POINTS:
        mapping = SimParameters(**values).as_mapping()
        meta["verdict_points"].append([name, mapping, t_end, max_steps])
        arrays[f"row_{name}"] = run_batch(Bodies.from_parameters([SimParameters.from_mapping(mapping)]),
                                          t_end, 0.05, max_steps=max_steps)[0]
    # sampled runs of the five cases
    for case, values in CASES.items():
        result = simulate(SimParameters(**values), 60.0, 0.05)
        arrays[f"simulate_{case}_y"] = result.trajectory.y
        arrays[f"simulate_{case}_stats"] = np.array([result.stats.nsteps, result.stats.nfev])
        summary = result.summary()
        arrays[f"simulate_{case}_row"] = summary.row
        arrays[f"simulate_{case}_flips"] = np.array(summary.flip_times)
    for key, value in node_ticks().items():
        arrays[f"ticks_{key}"] = value
    np.savez_compressed(HERE / "t0_golden.npz", **arrays)
    (HERE / "t0_golden.json").write_text(json.dumps(meta, indent=1) + "\n")
    verdicts = {name: int(arrays[f"row_{name}"][SUMMARY.offset("verdict")]) for name, *_ in VERDICT_POINTS}
    print("verdicts", verdicts, "random-point verdicts",
          sorted(set(arrays["rows_random"][:, SUMMARY.offset("verdict")].astype(int).tolist())))


if __name__ == "__main__":
    main()
