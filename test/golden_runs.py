"""Point sets of the identity tests, and the recorder of their golden results.

The golden file (``data/golden_runs.npz``) holds what the core computed for these sets
at commit f7f864d, before the batch, single runs and the node moved onto SIMD lanes
(issue 15): summary rows of the batch, and digests of simulate()'s trajectories and of
the node's tick-by-tick states. ``test_identity.py`` holds today's core to them bit for
bit. Regenerate (``.venv/bin/python test/golden_runs.py``) only for a change that is
meant to move the numbers, and say so in its commit.

Bit identity is a property of one machine's arithmetic: IEEE +, −, ×, ÷ and √ are
correctly rounded everywhere, but ``pow`` (the step-size control), ``log`` and
``arccos`` (the observer) come from the platform's libm.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_batch import _random_parameters  # noqa: E402

from quasirigid_sim import SimParameters, simulate  # noqa: E402
from quasirigid_sim.core.integrator import BlowUpError, Integrator  # noqa: E402

GOLDEN = Path(__file__).resolve().parent / "data" / "golden_runs.npz"
DT_OUT = 0.05
TILT = [np.pi / 2, 0.0, 0.01]


def issue_points(n: int = 3000) -> list[SimParameters]:
    """Issue 15's set: case (e), d ~ U[0.02, 0.4] then γ ~ U[0, 0.5] from default_rng(3)."""
    rng = np.random.default_rng(3)
    d = rng.uniform(0.02, 0.4, n)
    gamma = rng.uniform(0.0, 0.5, n)
    return [SimParameters(d=float(a), gamma=float(b)) for a, b in zip(d, gamma, strict=True)]


def loose_tolerance_points(n: int) -> list[SimParameters]:
    """Stiff Σ, loose tolerances, |S| up to 10³: some runs leave the moments' energy bound."""
    rng = np.random.default_rng(1)
    out = []
    for _ in range(n):
        e = rng.uniform(0, 3)
        out.append(SimParameters(rtol=10 ** -rng.uniform(3, 4), atol=10 ** -rng.uniform(3, 5),
                                 sigma=list(10 ** rng.uniform(-9, 0, 3)), gamma=list(rng.uniform(0, 0.5, 3)),
                                 d=list(rng.uniform(0, 1, 3)), angular_momentum=list(rng.normal(size=3) * 10 ** e),
                                 initial_rotvec=list(rng.normal(size=3))))
    return out


def batch_groups() -> list[tuple[str, list[SimParameters], float, int]]:
    """(name, parameters, t_end, max_steps) of the batch identity sets: every verdict, statuses 0, 2, 3, 4."""
    groups = [("random", _random_parameters(np.random.default_rng(2026), 240), 40.0, 1_000_000)]
    groups += [
        ("flipping", [SimParameters(d=0.0, gamma=0.0, initial_rotvec=TILT)], 300.0, 1_000_000),
        ("relaxed", [SimParameters(initial_rotvec=TILT)], 300.0, 1_000_000),
        ("precessing", [SimParameters(d=0.0, gamma=0.5, initial_rotvec=TILT)], 300.0, 1_000_000),
        ("intermediate", [SimParameters(initial_rotvec=[np.pi / 2, 0, 0])], 30.0, 1_000_000),
        ("minor_axis", [SimParameters(model="euler", initial_rotvec=[0.05, 0, 0])], 50.0, 1_000_000),
        ("blew_up", [SimParameters(angular_momentum=[0, 0, 1e100], initial_rotvec=TILT)], 1.0, 1_000_000),
        ("unfinished", [SimParameters(initial_rotvec=TILT), SimParameters(d=0.3, gamma=0.01)], 300.0, 50),
        ("issue set", issue_points()[::25], 300.0, 1_000_000),
    ]
    near = [SimParameters(initial_rotvec=[np.pi / 2, 0, t]) for t in np.logspace(-8, -1, 8)]
    near += [SimParameters(model="euler", initial_rotvec=[np.pi / 2, 0, t]) for t in np.logspace(-8, -1, 8)]
    near += [SimParameters(d=0.0, gamma=g, initial_rotvec=[np.pi / 2, 0, 1e-3]) for g in np.linspace(0, 0.5, 8)]
    groups.append(("near separatrix", near, 200.0, 1_000_000))
    rng = np.random.default_rng(5)
    edges = [SimParameters(angular_momentum=list(v / np.linalg.norm(v) * 10.0 ** e), initial_rotvec=TILT)
             for e, v in zip((40, 60, 80, 90, 99.9, 99.99), rng.normal(size=(6, 3)), strict=True)]
    edges += [SimParameters(sigma=1e-9, initial_rotvec=TILT), SimParameters(sigma=[1e-9, 0.1, 1e-6], gamma=0.0),
              SimParameters(rtol=1e-14, atol=1e-20), SimParameters(rtol=1e-3, atol=1e-3, d=0.4, gamma=0.0),
              SimParameters(model="euler", rtol=1e-3, atol=1e-3, initial_rotvec=[np.pi / 2, 0, 1e-12])]
    groups.append(("edges", edges, 2.0, 3000))
    groups.append(("loose tolerances", loose_tolerance_points(64), 5.0, 5000))
    return groups


def simulate_cases() -> list[tuple[SimParameters, float]]:
    """(parameters, t_end) of the single-run identity set: random bodies, long runs (chunked), blow-ups."""
    cases = [(p, 30.0) for p in _random_parameters(np.random.default_rng(11), 30)]
    cases += [(SimParameters(), 300.0), (SimParameters(d=0.0, gamma=0.0), 300.0), (SimParameters(d=0.3), 120.0)]
    cases += [(SimParameters(angular_momentum=[0, 0, 1e100]), 1.0), (loose_tolerance_points(16)[15], 5.0)]
    return cases


#: ticks of the node: (count, length); parameter changes (d, γ, Σ) at these tick indices
TICKS, TICK = 250, 0.04
CHANGES = {80: dict(d=0.3, gamma=0.02), 160: dict(sigma=0.05), 200: dict(d=0.0, gamma=0.4, sigma=[0.1, 0.2, 0.05])}


def node_cases() -> list[SimParameters]:
    """Bodies stepped tick by tick as the node steps them (d/γ/Σ changed between advances)."""
    return _random_parameters(np.random.default_rng(12), 10) + [SimParameters(), SimParameters(model="euler")]


def digest(*arrays: np.ndarray) -> str:
    """sha256 of the arrays' bytes (float64, C order)."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def simulate_record(params: SimParameters, t_end: float) -> list[float | str]:
    """[trajectory digest, nsteps, nfev, blow-up status (-1: none), t of the last sample]."""
    result = simulate(params, t_end, DT_OUT)
    traj = result.trajectory
    status = -1 if result.blow_up is None else int(result.blow_up.status)
    return [digest(traj.t, traj.y), result.stats.nsteps, result.stats.nfev, status, float(traj.t[-1])]


def node_record(params: SimParameters) -> list[float | str]:
    """[digest of (t, y) after every tick, nsteps, nfev, digest of a sampled advance after the ticks]."""
    integ = Integrator(params)
    states = []
    for k in range(1, TICKS + 1):
        if k in CHANGES:
            integ.set_parameters(params.replace(**CHANGES[k]))
        integ.advance(k * TICK)
        states.append(np.concatenate([[integ.t], integ.y]))
    # then one bulk advance with explicit sample times (the Integrator's other use)
    t0 = integ.t
    samples = integ.advance(t0 + 20.0, np.linspace(t0, t0 + 20.0, 77))
    return [digest(np.array(states)), integ.stats.nsteps, integ.stats.nfev, digest(samples)]


def node_failure() -> list[float]:
    """[status, t] of a node body that blows up on its first tick, and again on the next advance."""
    integ = Integrator(SimParameters(angular_momentum=[0, 0, 1e100]))
    try:
        integ.advance(1.0)
    except BlowUpError as err:
        first = err
    try:
        integ.advance(2.0)
    except BlowUpError as err:
        again = err
    return [int(first.status), first.t, int(again.status), again.t, float(first.samples.shape[0])]


def record() -> dict[str, np.ndarray]:
    from quasirigid_sim.core.batch import Bodies, run_batch

    out: dict[str, np.ndarray] = {}
    for k, (_, params, t_end, max_steps) in enumerate(batch_groups()):
        bodies = Bodies.from_parameters(params)
        out[f"batch{k}_packed"] = bodies.packed
        out[f"batch{k}_y0"] = bodies.y0
        out[f"batch{k}_rows"] = run_batch(bodies, t_end, DT_OUT, max_steps=max_steps, workers=1)
    sims = [simulate_record(p, t) for p, t in simulate_cases()]
    out["simulate_digest"] = np.array([s[0] for s in sims])
    out["simulate_numbers"] = np.array([s[1:] for s in sims], dtype=float)
    nodes = [node_record(p) for p in node_cases()]
    out["node_digest"] = np.array([[n[0], n[3]] for n in nodes])
    out["node_numbers"] = np.array([n[1:3] for n in nodes], dtype=float)
    out["node_failure"] = np.array(node_failure())
    return out


if __name__ == "__main__":
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=GOLDEN.parent.parent).stdout.strip()
    golden = record()
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, commit=np.array(commit), **golden)
    print(f"wrote {GOLDEN} (commit {commit})")
