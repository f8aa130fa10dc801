"""Sweep inputs (issue 13 items 4, 5, 7): ambiguous or oversized specs and bad command lines are one line,
exit 2, and create nothing; sweep-plot checks its store and its output before it draws."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from quasirigid_sim.cli import main
from quasirigid_sim.sweep import SpecError, load_spec, parse_spec, run_sweep
from quasirigid_sim.sweep.limits import driver_bytes_per_point, max_points

SMALL = {"base": {"preset": "case_e", "t_end": 5.0}, "axes": {"d": [0.0, 0.2], "gamma": [0.0, 0.5]}, "chunk": 2}


def _write_text(tmp_path: Path, text: str, name: str = "spec.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _one_line_exit_2(capsys, argv: list[str], fragment: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and fragment in err, err
    return err


def _refused(tmp_path: Path, capsys, text: str, key: str) -> str:
    """A spec text refused in one line naming ``key``, exit 2, and no store created."""
    out = tmp_path / "x.zarr"
    err = _one_line_exit_2(capsys, ["sweep", str(_write_text(tmp_path, text)), "--out", str(out)], f"'{key}'")
    assert "allowed" in err and not out.exists()
    return err


# --- item 4: ambiguous specs ---------------------------------------------------------------------------

@pytest.mark.parametrize("text, key", [
    ("axes: {d1: [0.1, 0.2], d: [0.3, 0.4]}", "axes.d"),          # d sets d1 too: which wins?
    ("axes: {d: [0.3], d1: [0.1, 0.2]}", "axes.d1"),
    ("axes: {box_sides1: [1, 2], rest_moments1: [0.1, 0.2]}", "axes.rest_moments1"),
    ("axes: {rest_moments2: [0.3], box_sides3: [2]}", "axes.box_sides3"),
    ("samples: {n: 4, ranges: {gamma: [0, 1], gamma2: [0, 1]}}", "samples.ranges.gamma2"),
    ("axes: {d: [0.1]}\naxes: {d: [0.2]}", "spec"),                # duplicate YAML keys
    ("axes: {d: [0.1], d: [0.2]}", "spec"),
    ("samples: {n: 4, ranges: {d: [0, 1], d: [0, 2]}}", "spec"),
    ("base: {preset: ''}\naxes: {d: [0.1]}", "base.preset"),
    ("base: {file: ''}\naxes: {d: [0.1]}", "base.file"),
    ("base: {publish_rate: 50}\naxes: {d: [0.1]}", "base.publish_rate"),
    ("axes: {angular_momentum_norm: [-1.0, 2.0]}", "axes.angular_momentum_norm"),
    ("samples: {n: 3, ranges: {angular_momentum_norm: [-1, 1]}}", "samples.ranges.angular_momentum_norm"),
    ("axes: {d: [0.1]}\nthresholds: {fit_min_samples: 0.5}", "thresholds.fit_min_samples"),
    ("axes: {d: [0.1]}\nthresholds: {fit_min: 0.2, fit_max: 0.1}", "thresholds.fit_min"),
    ("axes: {d: [0.1]}\nthresholds: {fit_min: 0.2}", "thresholds.fit_min"),      # against the default fit_max
    ("axes: {d: [0.1]}\nthresholds: {flip_threshold: 1.0}", "thresholds.flip_threshold"),
    ("axes: {d: [0.1]}\nthresholds: {flip_threshold: 1.5}", "thresholds.flip_threshold"),
    ("axes: {d: [0.1]}\nthresholds: {relaxed_angle_deg: 90.5}", "thresholds.relaxed_angle_deg"),
    ("axes: {d: [0.1]}\nthresholds: {relaxed_angle_deg: 0}", "thresholds.relaxed_angle_deg"),
])
def test_ambiguous_spec_is_refused_in_one_line(tmp_path, capsys, text, key):
    err = _refused(tmp_path, capsys, text, key)
    if key == "spec":   # a duplicate key is named by its place in the document
        path = "axes.d" if "axes: {d: [0.1]," in text else "samples.ranges.d" if "ranges" in text else "axes"
        assert f"'{path}' twice" in err and "line 1" in err


def test_edges_of_the_threshold_ranges_are_accepted():
    spec = parse_spec({"axes": {"d": [0.1]}, "thresholds": {"relaxed_angle_deg": 90, "flip_threshold": 0.999,
                                                           "fit_min": 0.1, "fit_max": 0.1}})
    assert spec.settings.relaxed_angle == pytest.approx(np.pi / 2) and spec.settings.fit_min == 0.1


def test_mass_with_box_sides_and_the_per_axis_components_of_different_parameters_are_not_ambiguous():
    spec = parse_spec({"base": {"box_sides": [1, 2, 4]}, "axes": {"mass": [1.0, 2.0], "d1": [0.1], "gamma2": [0.2]}})
    moments = [spec.parameters(i).rest_moments for i in range(2)]
    assert np.allclose(moments[1], 2 * moments[0])   # the box's moments scale with the swept mass


@pytest.mark.parametrize("args, fragment", [
    (["--scheduler", ""], "'scheduler'"),
    (["--workers", "0"], "'workers'"),
    (["--workers", str((os.cpu_count() or 1) * 64)], "'workers'"),
    (["--scheduler", "garbage"], "'scheduler'"),
    (["--scheduler", "http://127.0.0.1:8786"], "'scheduler'"),
    (["--scheduler", "tcp://[::1"], "'scheduler'"),
])
def test_bad_workers_or_scheduler_is_one_line_and_creates_nothing(tmp_path, capsys, args, fragment):
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump(SMALL))
    out = tmp_path / "x.zarr"
    _one_line_exit_2(capsys, ["sweep", str(spec), "--out", str(out), "--no-progress", *args], fragment)
    assert not out.exists()


# --- item 5: sizes, files, nesting -----------------------------------------------------------------------

@pytest.mark.parametrize("text, key, fragment", [
    ("axes: {d: {linspace: [0, 1, 1000000000000]}}", "axes.d.linspace", "values per axis"),
    ("axes: {d: {linspace: [0, 1, 100000000000000000000000]}}", "axes.d.linspace", "values per axis"),
    ("axes: {d: {linspace: [0, 1, 10000000]}, gamma: {linspace: [0, 1, 10000000]}}", "axes", "bytes per point"),
    ("samples: {n: 100000000000, ranges: {d: [0, 1]}}", "samples.n", "bytes per point"),
    ("samples: {n: 100000000000000000000000, ranges: {d: [0, 1]}}", "samples.n", "bytes per point"),
])
def test_sizes_above_the_memory_limit_are_refused_before_allocating(tmp_path, capsys, text, key, fragment):
    err = _refused(tmp_path, capsys, text, key)
    assert fragment in err and "at most" in err


def test_a_count_written_as_a_float_is_refused(tmp_path, capsys):
    _refused(tmp_path, capsys, "samples: {n: 1e23, ranges: {d: [0, 1]}}", "samples.n")


def test_the_limit_is_the_memory_the_driver_needs_per_point():
    # no row, text or flag per point: a grid holds its list of blocks (about a byte per point at the
    # default chunk), a random design nothing more (drawn block by block), a Latin hypercube its values
    assert driver_bytes_per_point(0) < 2 and driver_bytes_per_point(0, chunk=1) > 100
    assert driver_bytes_per_point(3) == driver_bytes_per_point(2) < 1
    assert driver_bytes_per_point(3, design="lhs") - driver_bytes_per_point(2, design="lhs") == 32
    spec = parse_spec({"axes": {"d": {"linspace": [0, 1, 1000]}, "gamma": {"linspace": [0, 1, 1000]}}})
    assert spec.size == 10**6 <= max_points(0) / 1000   # a billion-point grid would fit on a machine of this size
    assert 10**7 <= max_points(2) / 10   # and a random design of 10⁸ points


def test_a_logspace_that_overflows_is_refused(tmp_path, capsys):
    _refused(tmp_path, capsys, "axes: {sigma: {logspace: [0, 400, 3]}}", "axes.sigma.logspace")


def test_an_axis_is_validated_by_its_extremes_and_each_value_with_thermal_noise(tmp_path, capsys):
    # without noise an axis's allowed values are an interval: the extremes name the fault
    _refused(tmp_path, capsys, "axes: {d: {linspace: [-1, 1, 1001]}}", "axes.d")
    _refused(tmp_path, capsys, "axes: {rtol: [1.0e-8, 1.0e-2, 1.0e-9]}", "axes.rtol")
    with pytest.raises(SpecError, match="'axes.sigma'"):
        parse_spec({"base": {"temperature": 0.01}, "axes": {"sigma": [0.1, 0.0, 0.2]}})


@pytest.mark.parametrize("text, key", [
    ("base: {t_end: 1.0e300}\naxes: {d: [0.1]}", "base.t_end"),
    ("base: {t_end: 300, dt_out: 1.0e-300}\naxes: {d: [0.1]}", "base.dt_out"),
])
def test_a_sample_count_beyond_an_exact_index_is_refused(tmp_path, capsys, text, key):
    _refused(tmp_path, capsys, text, key)


def test_a_base_file_that_is_a_device_or_too_big_is_refused(tmp_path, capsys):
    t0 = __import__("time").monotonic()
    _refused(tmp_path, capsys, "base: {file: /dev/zero}\naxes: {d: [0.1]}", "base.file")
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * (17 << 20) + "\n")
    _refused(tmp_path, capsys, f"base: {{file: {big}}}\naxes: {{d: [0.1]}}", "base.file")
    assert __import__("time").monotonic() - t0 < 10
    _one_line_exit_2(capsys, ["sweep", "/dev/zero", "--out", str(tmp_path / "x.zarr")], "'spec'")


def test_deep_nesting_is_refused_in_one_line(tmp_path, capsys):
    deep = "axes: {d: " + "[" * 5000 + "0.1" + "]" * 5000 + "}"
    _refused(tmp_path, capsys, deep, "spec")
    sys.setrecursionlimit(sys.getrecursionlimit())   # unchanged


# --- item 1 (spec side): a relative file: is relative to the spec --------------------------------------------

def test_a_relative_base_file_is_read_beside_the_spec_not_the_working_directory(tmp_path, monkeypatch):
    folder = tmp_path / "specs"
    folder.mkdir()
    (folder / "body.yaml").write_text("/**:\n  ros__parameters:\n    sigma: 0.07\n")
    spec = _write_text(folder, "base: {file: body.yaml, t_end: 5}\naxes: {d: [0.1]}")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "body.yaml").write_text("/**:\n  ros__parameters:\n    sigma: 0.5\n")
    monkeypatch.chdir(elsewhere)
    assert np.all(load_spec(spec).parameters(0).sigma == 0.07)
    assert np.all(load_spec(Path("..") / "specs" / "spec.yaml").parameters(0).sigma == 0.07)


def test_node_keys_of_a_base_file_are_ignored_but_not_in_the_spec(tmp_path):
    body = tmp_path / "node.yaml"
    body.write_text("/**:\n  ros__parameters:\n    sigma: 0.07\n    publish_rate: 50.0\n")
    spec = load_spec(_write_text(tmp_path, "base: {file: node.yaml, t_end: 5}\naxes: {d: [0.1]}"))
    assert "publish_rate" not in spec.base_values
    with pytest.raises(SpecError, match="'base.publish_rate'"):
        parse_spec({"base": {"publish_rate": 50.0}, "axes": {"d": [0.1]}})


def test_a_valid_spec_still_runs(tmp_path):
    out = tmp_path / "ok.zarr"
    run_sweep(parse_spec(SMALL), out, progress=False)
    assert out.is_dir()


# --- item 7: sweep-plot --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grid_store(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plot") / "grid.zarr"
    run_sweep(parse_spec(SMALL), out, progress=False)
    return out


def _edit_metadata(store: Path, edit) -> None:
    """Change a copy's consolidated metadata and its root .zattrs alike."""
    path = store / ".zmetadata"
    meta = json.loads(path.read_text())
    edit(meta["metadata"])
    path.write_text(json.dumps(meta))
    (store / ".zattrs").write_text(json.dumps(meta["metadata"][".zattrs"]))


def _without_variable(store: Path) -> None:
    _edit_metadata(store, lambda m: [m.pop(k) for k in list(m) if k.startswith("tail_rate/")])
    shutil.rmtree(store / "tail_rate")


def _no_points(store: Path) -> None:
    """The store as created: no chunk of any variable (the coordinates kept)."""
    for folder in store.iterdir():
        if folder.is_dir() and folder.name not in ("d", "gamma", "axis"):
            for chunk in folder.iterdir():
                if chunk.name[0].isdigit():
                    chunk.unlink()


@pytest.mark.parametrize("change, args, fragment", [
    (None, ["--x", "d", "--y", "d"], "'y'"),
    (None, ["--x", "axis", "--y", "gamma"], "'x'"),
    (None, ["--x", "gamma", "--y", "axis"], "'y'"),
    (_without_variable, ["--x", "d", "--y", "gamma"], "tail_rate"),
    (lambda s: _edit_metadata(s, lambda m: m[".zattrs"].pop("spec")), ["--x", "d", "--y", "gamma"], "'spec'"),
    (lambda s: _edit_metadata(s, lambda m: m[".zattrs"].update(spec="{broken")), ["--x", "d", "--y", "gamma"],
     "'spec'"),
    (lambda s: _edit_metadata(s, lambda m: m[".zattrs"].update(spec='{"axes": 3}')), ["--x", "d", "--y", "gamma"],
     "'spec'"),
    (_no_points, ["--x", "d", "--y", "gamma"], "no computed points"),
])
def test_sweep_plot_of_a_bad_store_or_axes_is_one_line(tmp_path, capsys, grid_store, change, args, fragment):
    store = tmp_path / "copy.zarr"
    shutil.copytree(grid_store, store)
    if change is not None:
        change(store)
    png = tmp_path / "map.png"
    _one_line_exit_2(capsys, ["sweep-plot", str(store), *args, "--out", str(png)], fragment)
    assert not png.exists()


def test_sweep_plot_of_an_empty_directory_or_a_random_design_is_one_line(tmp_path, capsys):
    empty = tmp_path / "empty.zarr"
    empty.mkdir()
    _one_line_exit_2(capsys, ["sweep-plot", str(empty), "--x", "d", "--y", "gamma", "--out",
                              str(tmp_path / "a.png")], "'store'")
    design = tmp_path / "design.zarr"
    run_sweep(parse_spec({"base": {"t_end": 5.0}, "samples": {"n": 3, "ranges": {"d": [0, 0.2]}}}), design,
              progress=False)
    _one_line_exit_2(capsys, ["sweep-plot", str(design), "--x", "sample", "--y", "d", "--out",
                              str(tmp_path / "a.png")], "two grid dimensions for the maps (this one has sample)")


@pytest.mark.parametrize("make_out, fragment", [
    (lambda t: (t / "dir.png").mkdir() or t / "dir.png", "not a directory"),
    (lambda t: t / "map.xyz", "png"),
    (lambda t: t / "map", "png"),
    (lambda t: (t / "file").write_text("x") and t / "file" / "map.png", "existing directory"),
    (lambda t: t / "missing" / "map.png", "existing directory"),
    (lambda t: Path("/proc/map.png"), "writable"),
])
def test_sweep_plot_checks_its_output_before_plotting(tmp_path, capsys, grid_store, make_out, fragment):
    out = make_out(tmp_path)
    _one_line_exit_2(capsys, ["sweep-plot", str(grid_store), "--x", "d", "--y", "gamma", "--out", str(out)],
                     fragment)


def test_sweep_plot_refuses_to_overwrite_an_image_without_overwrite(tmp_path, capsys, grid_store):
    png = tmp_path / "map.png"
    png.write_bytes(b"mine")
    argv = ["sweep-plot", str(grid_store), "--x", "d", "--y", "gamma", "--out", str(png)]
    _one_line_exit_2(capsys, argv, "--overwrite")
    assert png.read_bytes() == b"mine"
    assert main([*argv, "--overwrite"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
