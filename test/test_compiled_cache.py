"""The compiled kernels' disk cache follows every source file of the core (core/_compiled.py).

numba keys a cached kernel by its own file only; the kernels fold the layouts of
core/layout.py into their machine code. Reordering the summary table must
therefore compile afresh, or the summary kernels write at the old offsets.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import quasirigid_sim

PROBE = """
import json, quasirigid_sim
from quasirigid_sim import SimParameters, simulate
result = simulate(SimParameters(), 5.0, 0.05)
summary = result.summary()
print(json.dumps({"file": quasirigid_sim.__file__,
                  "K_rot": [summary.final_energies["K_rot"], float(result.trajectory.rotational_energy[-1])],
                  "K_dil": [summary.final_energies["K_dil"], float(result.trajectory.dilational_energy[-1])]}))
"""


def _probe(root: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=root, capture_output=True, text=True, env=env,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_reordering_the_summary_table_recompiles_the_kernels_that_use_it(tmp_path):
    package = Path(quasirigid_sim.__file__).parent
    copy = tmp_path / "quasirigid_sim"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    first = _probe(tmp_path)
    assert Path(first["file"]).resolve().is_relative_to(tmp_path.resolve())   # the copy, not the install
    assert first["K_rot"][0] == first["K_rot"][1] and first["K_dil"][0] == first["K_dil"][1]
    assert list((copy / "core" / "__pycache__").glob("numba-*")), "kernels were not cached in the core's digest dir"
    # swap the K_rot and K_dil rows of the summary table: their offsets trade places
    layout = copy / "core" / "layout.py"
    text = layout.read_text()
    rows = re.findall(r'^    Field\("K_(?:rot|dil)".*\n', text, flags=re.M)
    assert len(rows) == 2
    text = text.replace(rows[0] + rows[1], rows[1] + rows[0])
    layout.write_text(text)
    second = _probe(tmp_path)
    assert second["K_rot"][0] == second["K_rot"][1], "the summary kernel wrote K_rot at its old offset"
    assert second["K_dil"][0] == second["K_dil"][1]
    assert second["K_rot"][1] != second["K_dil"][1]   # the swap is visible if it goes wrong


def test_a_deferred_import_is_refused_in_its_own_thread_only():
    # the finder is on sys.meta_path, which every thread shares: another thread importing the deferred
    # module meanwhile (a Dask worker's task, a threaded program) used to get ModuleNotFoundError
    import sys
    import threading

    from quasirigid_sim.core._compiled import _deferring

    name = "wave"
    sys.modules.pop(name, None)
    other: list[object] = []
    with _deferring({name}):
        with pytest.raises(ModuleNotFoundError, match="imported when it is used"):
            __import__(name)
        thread = threading.Thread(target=lambda: other.append(__import__(name)))
        thread.start()
        thread.join()
    assert other and other[0].__name__ == name
