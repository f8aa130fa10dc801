"""An earlier commit's core, measured side by side with today's in the same benchmark run.

:func:`snapshot` extracts the package of a commit (``git archive``) into
``.bench-baseline/<commit>`` (kept, so its numba cache is warm the next time);
:class:`Baseline` runs it in a child process that answers timing requests, so a
benchmark can alternate the old and the new code, paired, on the same inputs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: the commit before the SIMD lanes (issue 15): "today's scalar batch"
SCALAR_COMMIT = "f7f864d"

SERVER = r"""
import hashlib, json, sys, time
import numpy as np
from quasirigid_sim import SimParameters, simulate
from quasirigid_sim.core.batch import Bodies, run_batch
from quasirigid_sim.core.integrator import Integrator

def batch(path, t_end, dt_out, workers, **kw):
    from quasirigid_sim.core.layout import N_PARAMS, SUMMARY
    data = np.load(path)
    # today's packed vector appends the thermal parameters to this commit's: its own columns
    bodies = Bodies(data["y0"], data["packed"][:, :N_PARAMS], data["rtol"], data["atol"])
    wall, cpu = time.perf_counter(), time.process_time()
    rows = run_batch(bodies, t_end, dt_out, workers=workers, **kw)
    return {"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu,
            "digest": hashlib.sha256(np.ascontiguousarray(rows).tobytes()).hexdigest(),
            "fields": [f.name for f in SUMMARY.fields]}

def ticks(n, tick):
    integ = Integrator(SimParameters())
    cpu = time.process_time()
    for k in range(1, n + 1):
        integ.advance(k * tick)
    return {"cpu": time.process_time() - cpu, "steps": integ.stats.nsteps}

def single(t_end, dt_out):
    cpu = time.process_time()
    result = simulate(SimParameters(), t_end, dt_out)
    return {"cpu": time.process_time() - cpu, "steps": result.stats.nsteps}

print(json.dumps({"ready": True, "file": __import__("quasirigid_sim").__file__}), flush=True)
for line in sys.stdin:
    request = json.loads(line)
    print(json.dumps(globals()[request.pop("call")](**request)), flush=True)
"""


def snapshot(commit: str) -> Path:
    """The directory holding ``quasirigid_sim`` as of ``commit`` (extracted once)."""
    full = subprocess.run(["git", "rev-parse", "--short", commit], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()
    target = ROOT / ".bench-baseline" / full
    if not (target / "quasirigid_sim" / "__init__.py").exists():
        target.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", full, "quasirigid_sim"], cwd=ROOT, capture_output=True,
                                 check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(target)], input=archive, check=True)
    return target


class Baseline:
    """A child process running ``commit``'s core; ``call(name, **kw)`` runs one of SERVER's functions."""

    def __init__(self, commit: str = SCALAR_COMMIT) -> None:
        self.commit = commit
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        root = snapshot(commit)
        env["PYTHONPATH"] = str(root)
        # run in the snapshot: python -c puts the working directory first on sys.path
        self._proc = subprocess.Popen([sys.executable, "-c", SERVER], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, text=True, env=env, cwd=root)
        ready = self._read()
        if not Path(ready["file"]).resolve().is_relative_to(root.resolve()):
            raise RuntimeError(f"the baseline process imported {ready['file']}, not the snapshot in {root}")

    def _read(self) -> dict[str, Any]:
        line = self._proc.stdout.readline() if self._proc.stdout else ""
        if not line:
            raise RuntimeError(f"the baseline process of {self.commit} ended (exit {self._proc.poll()})")
        return json.loads(line)

    def call(self, name: str, **kw: Any) -> dict[str, Any]:
        """Run SERVER's function ``name`` in the child; its JSON answer."""
        assert self._proc.stdin is not None
        self._proc.stdin.write(json.dumps({"call": name, **kw}) + "\n")
        self._proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        """End the child (it exits when its input closes)."""
        if self._proc.stdin:
            self._proc.stdin.close()
        self._proc.wait(timeout=60)

    def __enter__(self) -> Baseline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
