"""Issue 15 parts 3-4: a lean sweep process and a driver whose memory is O(chunk).

The figures (start-up, µs per point, peak RSS) are measured in benchmarks/bench_sweep.py; these tests
hold what the figures rest on: the packed blocks equal the per-point parameters bit for bit, the CLI
starts without the compiled core, and the template holds no data.
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from quasirigid_sim.core.batch import Bodies
from quasirigid_sim.sweep import parse_spec
from quasirigid_sim.sweep.runner import COORD_CHUNK, CompactBodies, create_store, data_arrays
from quasirigid_sim.sweep.spec import COLUMN_NAMES, StreamedDesign

SPECS = {
    "grid d gamma tilt": {"base": {"preset": "case_e", "t_end": 1},
                          "axes": {"d": [0, 0.1, 0.3], "gamma": [0.0, 0.5], "tilt": [0.01, 0.2]}},
    "components, |S|": {"base": {"preset": "case_b", "t_end": 1},
                        "axes": {"d2": [0, 0.1], "sigma3": [0.05, 0.2], "rest_moments1": [0.05, 0.06],
                                 "angular_momentum_norm": [1, 3.5]}},
    "rigid, tolerances": {"base": {"model": "euler", "t_end": 1},
                          "axes": {"rest_moments2": [0.2, 0.3], "rtol": [1e-9, 1e-8], "atol": [1e-12, 1e-11]}},
    "given M(0), Π(0)": {"base": {"initial_moments": [0.07, 0.26, 1.01], "initial_dilational_momentum": [0.01, 0, 0],
                                  "t_end": 1}, "axes": {"rest_moments2": [0.2, 0.3], "gamma1": [0.1, 0.2]}},
    "random design": {"base": {"t_end": 1}, "samples": {"n": 400, "seed": 3, "design": "random", "ranges": {
        "d": [0.02, 0.4], "gamma": [0, 0.5], "tilt": [0.001, 0.3], "sigma1": [0.05, 0.2], "atol": [1e-13, 1e-11]}}},
    "mass and box (per point)": {"base": {"t_end": 1},
                                 "samples": {"n": 40, "seed": 3, "ranges": {"mass": [0.5, 2], "box_sides1": [0.5, 1]}}},
    "thermal base (per point)": {"base": {"t_end": 1, "temperature": 0.01},
                                 "samples": {"n": 20, "seed": 3, "ranges": {"d": [0.1, 0.2]}}},
}


def test_the_list_of_a_body_s_arrays_is_the_constructor_s():
    """Bodies.ARRAYS names what the tests below (and CompactBodies, subset) go through: every array the
    constructor takes, in its order."""
    import inspect

    assert Bodies.ARRAYS == tuple(inspect.signature(Bodies).parameters)


@pytest.mark.parametrize("name", SPECS)
def test_a_block_packed_as_arrays_is_the_per_point_parameters_bit_for_bit(name):
    spec = parse_spec(SPECS[name])
    indices = np.random.default_rng(5).permutation(spec.size)[:300]   # any order, any subset
    packed = spec.bodies(indices)
    single = Bodies.from_parameters([spec.parameters(int(i)) for i in indices], streams=indices)
    for key in Bodies.ARRAYS:
        got, want = getattr(packed, key), getattr(single, key)
        assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True), (name, key)
    # the array path is the one taken for the names it covers, and only without thermal noise
    names = set(spec.dims if spec.is_grid else spec.design_names)
    assert (names <= set(COLUMN_NAMES) and spec.base.temperature == 0) == ("per point" not in name)


@pytest.mark.parametrize("name", SPECS)
def test_a_dask_task_carries_its_bodies_compacted_and_gets_them_back_bit_for_bit(name):
    spec = parse_spec(SPECS[name])
    bodies = spec.bodies(np.arange(spec.size))
    zeros = np.flatnonzero((bodies.packed == 0.0).all(axis=0))
    bodies.packed[::3, zeros] = -0.0   # equal to 0.0, but not the same bits: kept
    bodies.y0[1::2, 0] = np.frombuffer(np.uint64(0x7FF8000000000001).tobytes(), float)[0]   # a NaN payload too
    compact = pickle.loads(pickle.dumps(CompactBodies(bodies), protocol=5))
    again = compact.bodies()
    for key in Bodies.ARRAYS:
        got, want = getattr(again, key), getattr(bodies, key)
        assert got.dtype == want.dtype and got.shape == want.shape and (got.view("u8") == want.view("u8")).all(), key
    sent = sum(values.nbytes + row.nbytes for _, row, _, values in compact.parts.values())
    whole = sum(getattr(bodies, key).nbytes for key in Bodies.ARRAYS)
    print(f"\n{name}: a task carries {sent} of {whole} bytes")
    assert sent < whole
    empty = CompactBodies(bodies.subset(np.arange(0))).bodies()
    assert len(empty) == 0 and empty.packed.shape == (0, bodies.packed.shape[1])


def test_the_cli_starts_without_the_compiled_core_or_the_store_libraries():
    probe = ("import contextlib, io, json, sys\n"
             "from quasirigid_sim.cli import main\n"
             "with contextlib.redirect_stdout(io.StringIO()) as text:\n"
             "    try:\n        main(['--help'])\n    except SystemExit:\n        pass\n"
             "heavy = ('numba', 'xarray', 'zarr', 'dask', 'scipy', 'pandas', 'quasirigid_sim.core.batch')\n"
             "print(json.dumps([sorted(m for m in sys.modules if m.split('.')[0] in heavy or m in heavy),\n"
             "                  'sweep' in text.getvalue()]))\n")
    loaded, helped = json.loads(subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                                               check=True).stdout)
    assert helped and loaded == []


SWEEP_PROBE = """
import json, sys
measured = "coverage" in sys.modules   # a coverage run (pytest-cov in subprocesses): numba then keeps it
from quasirigid_sim.cli import main
code = main(['sweep', sys.argv[1], '--out', sys.argv[2], '--no-progress'])
from numba.core.dispatcher import Dispatcher
kernels = {f"{name.split('.')[-1]}.{attr}": value for name, module in list(sys.modules.items())
           if name.startswith('quasirigid_sim.core.') for attr, value in vars(module).items()
           if isinstance(value, Dispatcher) and value.py_func.__module__ == name}
print(json.dumps({"code": code, "loaded": sorted(k for k, v in kernels.items() if v.signatures),
                  "kernels": len(kernels), "modules": sorted(set(sys.modules) - ({"coverage"} if measured else set()))}))
"""


@pytest.mark.parametrize("temperature", [0.0, 0.01])
def test_a_sweep_process_loads_only_the_kernels_its_bodies_run_and_no_scipy_linalg(tmp_path, temperature):
    spec = tmp_path / "one.yaml"
    spec.write_text(json.dumps({"base": {"preset": "case_e", "t_end": 0.5, "temperature": temperature},
                                "samples": {"n": 2, "seed": 3, "design": "random", "ranges": {"d": [0.02, 0.4]}}}))
    done = subprocess.run([sys.executable, "-c", SWEEP_PROBE, str(spec), str(tmp_path / "s.zarr")],
                          capture_output=True, text=True, check=True)
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["code"] == 0 and got["kernels"] > 50   # the probe sees the core's kernels
    stochastic = [k for k in got["loaded"] if k.split(".")[0] in ("thermal", "sde", "rng")]
    if temperature == 0:   # the batch's driver and its workspace views, nothing of the stochastic path
        assert got["loaded"] == ["lanes.advance_batch", "lanes.lane_views"]
    else:   # the control: a thermal spec does load the stochastic kernels, so the probe can see them
        assert stochastic
    # numba imports scipy.linalg only to probe for BLAS (core/_compiled.py), the sweep needs neither it
    # nor the analysis libraries
    heavy = {"scipy.linalg", "scipy.stats", "xarray", "pandas", "matplotlib", "dask", "distributed", "coverage"}
    assert heavy.isdisjoint(got["modules"]), heavy & set(got["modules"])
    assert "numba.np.arraymath" in got["modules"]   # numba's registries did load (the kernels ran)


def test_numba_compiles_blas_calls_after_its_scipy_probe_was_deferred():
    """What the deferral of scipy.linalg must not break: other code's np.dot and np.correlate in numba."""
    probe = ("import sys\nimport numpy as np\nimport quasirigid_sim.core._compiled\nimport numba\n"
             "assert 'scipy.linalg' not in sys.modules\n"
             "dot = numba.njit(lambda a, b: np.dot(a, b))\ncorr = numba.njit(lambda a, b: np.correlate(a, b))\n"
             "a, b = np.arange(6.0).reshape(2, 3), np.arange(3.0)\n"
             "assert np.array_equal(dot(a, b), a @ b)\n"
             "assert np.array_equal(corr(np.arange(5.0), b), np.correlate(np.arange(5.0), b))\n"
             "import numba.np.arraymath as m\nprint(m._HAVE_BLAS, 'scipy.linalg' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["True", "True"]


def test_the_sweep_command_reads_the_entry_points_once_and_the_same_ones():
    probe = ("import importlib.metadata as metadata, json\n"
             "from quasirigid_sim.cli import read_entry_points_once\n"
             "scans = []\nplain = metadata.distributions\n"
             "metadata.distributions = lambda **kw: scans.append(1) or plain(**kw)\n"
             "read_entry_points_once()\nread_entry_points_once()\n"
             "groups = ('numba_extensions', 'numcodecs.codecs', 'zarr.codecs', 'console_scripts')\n"
             "got = [sorted(e.name for e in metadata.entry_points(group=g)) for g in groups]\n"
             "everything = sorted(metadata.entry_points().groups)\n"
             "memo_scans = len(scans)\n"
             "want = [sorted(e.name for e in metadata.entry_points.__wrapped__(group=g)) for g in groups]\n"
             "print(json.dumps([memo_scans, got, want, everything == sorted(metadata.entry_points.__wrapped__().groups)]))\n")
    scans, got, want, same_groups = json.loads(subprocess.run([sys.executable, "-c", probe], capture_output=True,
                                                              text=True, check=True).stdout)
    assert scans == 1   # one scan for the memo's five calls (the comparison then scans per call)
    assert got == want and "quasirigid-sim" in got[3] and same_groups


def test_the_template_is_metadata_and_coordinates_only(tmp_path):
    spec = parse_spec({"base": {"t_end": 0.1}, "chunk": 1000,
                       "samples": {"n": 300_000, "seed": 1, "design": "random", "ranges": {"d": [0, 0.4]}}})
    out = tmp_path / "s.zarr"
    create_store(spec, out)
    for array in data_arrays(spec):   # no data chunk written: .zarray and .zattrs only
        assert sorted(p.name for p in (out / array.name).iterdir()) == [".zarray", ".zattrs"], array.name
    ds = xr.open_zarr(out)
    assert np.array_equal(ds["d"].values, spec.design[:, 0]) and np.array_equal(ds["sample"], np.arange(spec.size))
    # a coordinate in pieces of COORD_CHUNK (written one at a time), the data in the spec's chunks
    assert spec.size > COORD_CHUNK and ds["d"].encoding["chunks"] == (COORD_CHUNK,)
    assert ds["verdict"].encoding["chunks"] == (1000,)
    assert np.isnan(ds["K_rot"][:5]).all() and (ds["completed"][:5] == 0).all()


def test_a_random_design_drawn_block_by_block_is_the_whole_draw():
    low, high = np.array([0.02, 0.0, -1.0]), np.array([0.4, 0.5, 3.0])
    for seed in (0, 3, 2**40):
        whole = np.random.default_rng(seed).random((1001, 3))
        whole *= high - low
        whole += low
        design = StreamedDesign(1001, seed, low, high)
        index = np.array([5, 3, 900, 17])
        assert np.array_equal(design.rows(0, 1001), whole) and np.array_equal(design[100:437, 1], whole[100:437, 1])
        assert np.array_equal(design[index, 2], whole[index, 2]) and np.array_equal(design[999], whole[999])
        assert np.array_equal(design[::7, 0], whole[::7, 0])
    spec = parse_spec({"samples": {"n": 50, "seed": 4, "design": "random", "ranges": {"d": [0, 0.4], "gamma": [0, 1]}}})
    assert np.array_equal([list(spec.point(i).values()) for i in range(50)],
                          np.random.default_rng(4).random((50, 2)) * [0.4, 1.0])


def test_bodies_refuse_keys_the_random_streams_would_cut():
    """A stream key's words are read as 32 bits (the replica as 16): a wider one would be cut silently
    and two bodies would share a stream, so Bodies refuses it; the largest values are accepted."""
    from quasirigid_sim import SimParameters
    from quasirigid_sim.core.layout import REPLICA_LIMIT

    one = Bodies.from_parameters([SimParameters(temperature=0.1, seed=7)])
    for column, largest in ((0, 2**32 - 1), (1, 2**32 - 1), (2, 2**32 - 1), (3, REPLICA_LIMIT - 1)):
        keys = one.keys.copy()
        keys[0, column] = largest
        Bodies(one.y0, one.packed, one.rtol, one.atol, keys)
        keys[0, column] = largest + 1
        with pytest.raises(ValueError, match="keys outside"):
            Bodies(one.y0, one.packed, one.rtol, one.atol, keys)
