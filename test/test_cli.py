"""The ``quasirigid-sim`` command, run as users run it (a subprocess)."""

from __future__ import annotations

import csv
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quasirigid_sim import CSV_COLUMNS, load_config, preset_path, simulate
from quasirigid_sim.cli import main
from quasirigid_sim.core.parameters import PRESET_TILT, SIGMA_MIN, number_text


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "quasirigid_sim.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


def test_run_writes_the_csv_columns_and_samples(tmp_path):
    out = tmp_path / "e.csv"
    proc = cli("run", "--preset", "case_e", "--t-end", 20, "--dt-out", 0.1, "--csv", out)
    assert proc.returncode == 0, proc.stderr
    assert "verdict:" in proc.stdout and "flips:" in proc.stdout and "relaxation time:" in proc.stdout
    with open(out) as fh:
        header = fh.readline().strip().split(",")
    assert tuple(header) == CSV_COLUMNS
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (201, len(CSV_COLUMNS))
    assert (data[:, CSV_COLUMNS.index("T")] == 0).all()   # the deterministic model is T = 0
    assert np.allclose(data[:, 0], 0.1 * np.arange(201), atol=1e-12)
    assert data[-1, 0] == pytest.approx(20.0)
    params, _, _ = load_config(preset_path("case_e"))
    traj = simulate(params, 20.0, 0.1).trajectory
    column = {name: k for k, name in enumerate(CSV_COLUMNS)}
    quaternion = data[:, [column[c] for c in ("qw", "qx", "qy", "qz")]]
    assert np.allclose(quaternion, traj.quaternion, atol=1e-15)
    e_mech, e_diss = data[:, column["E_mech"]], data[:, column["E_dissipated"]]
    assert np.allclose(e_mech + e_diss, e_mech[0], rtol=1e-8)   # E_mech + E_diss const
    assert np.allclose(np.linalg.norm(quaternion, axis=1), 1.0, atol=1e-14)


def test_flags_override_the_preset_and_per_axis_values(tmp_path):
    out = tmp_path / "x.csv"
    proc = cli("run", "--preset", "case_b", "--model", "dissipative", "--d", 0.1, 0.2, 0.3,
               "--gamma", 0.05, "--t-end", 5, "--csv", out, "--no-progress")
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(open(out)))
    assert float(rows[-1]["E_dissipated"]) > 0       # d was really applied (case_b has none)


def test_exact_initial_state_is_one_flag_away(tmp_path):
    out = tmp_path / "x.csv"
    proc = cli("run", "--preset", "case_a", "--exact-initial-state", "--t-end", 1, "--csv", out)
    assert proc.returncode == 0, proc.stderr
    first = np.loadtxt(out, delimiter=",", skiprows=1)[0]
    quaternion = first[[CSV_COLUMNS.index(c) for c in ("qw", "qx", "qy", "qz")]]
    assert np.allclose(quaternion, [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0], atol=1e-15)


@pytest.mark.parametrize("args, fragment", [
    (["run", "--d", "-1"], "'d'"),
    (["run", "--gamma", "1", "2"], "'gamma'"),
    (["run", "--sigma", "0"], "'sigma'"),
    (["run", "--t-end", "-5"], "'t_end'"),
    (["run", "--dt-out", "0"], "'dt_out'"),
    (["run", "--initial-rotvec", "1", "2"], "'initial_rotvec'"),
    (["run", "--preset", "case_z"], "'preset'"),
    (["run", "--rtol", "0.5"], "'rtol'"),
    (["run", "--frobnicate"], "unrecognized arguments"),
    (["run", "--d", "abc"], "invalid float value"),
])
def test_bad_input_is_one_line_and_exit_2(args, fragment):
    proc = cli(*args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_yaml_with_unknown_key_or_bad_value_is_rejected(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    d: 0.1\n    dee: 0.2\n")
    proc = cli("run", "--config", bad)
    assert proc.returncode == 2 and "'dee'" in proc.stderr and "Traceback" not in proc.stderr
    bad.write_text("/**:\n  ros__parameters:\n    sigma: -0.1\n")
    proc = cli("run", "--config", bad)
    assert proc.returncode == 2 and "'sigma'" in proc.stderr and f"≥ {number_text(SIGMA_MIN)}" in proc.stderr
    bad.write_text("just a string\n")
    proc = cli("run", "--config", bad)
    assert proc.returncode == 2 and "ros__parameters" in proc.stderr


def test_presets_carry_an_explicit_tilt_and_load_as_ros_parameter_files():
    for case in "abcde":
        params, node, run = load_config(preset_path(f"case_{case}"))
        assert params.initial_rotvec[2] == PRESET_TILT
        assert run["t_end"] == 300.0
        text = Path(preset_path(f"case_{case}")).read_text()
        assert "/**:" in text and "ros__parameters:" in text


@pytest.mark.slow
def test_paper_writes_figure_and_a_table_that_states_the_claim(tmp_path):
    proc = cli("paper", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    table = (tmp_path / "cases.md").read_text()
    assert "claim holds in all five cases" in table
    rows = list(csv.DictReader(open(tmp_path / "cases.csv")))
    assert [r["case"] for r in rows] == list("abcde")
    assert [r["verdict"] for r in rows] == ["flipping"] * 3 + ["relaxed"] * 2
    png = (tmp_path / "fig2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 100_000


def test_help_lists_the_commands_and_flags():
    proc = cli("run", "--help")
    assert proc.returncode == 0
    for flag in ("--config", "--model", "--d", "--gamma", "--sigma", "--initial-rotvec", "--t-end",
                 "--dt-out", "--rtol", "--csv", "--exact-initial-state"):
        assert flag in proc.stdout


def test_tiny_sigma_runs_and_atol_outside_its_range_is_refused(capsys):
    # sigma 1e-9 used to raise ZeroDivisionError inside the compiled stages
    assert main(["run", "--sigma", "1e-9", "--t-end", "1", "--no-progress"]) == 0
    assert main(["run", "--atol", "1e-21", "--t-end", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "'atol'" in err and "[1e-20, 1e-3]" in err
    assert main(["run", "--atol", "1e-20", "--t-end", "1", "--no-progress"]) == 0


def test_parameter_files_follow_ros_number_rules_and_bad_files_are_one_line(tmp_path, capsys):
    good = tmp_path / "good.yaml"
    good.write_text("/**:\n  ros__parameters:\n    sigma: 1e-3\n    d: 2e-1\n")
    assert main(["run", "--config", str(good), "--t-end", "1", "--no-progress"]) == 0
    from quasirigid_sim.core.config import load_config

    params, _, _ = load_config(good)
    assert np.allclose(params.sigma, 1e-3) and np.allclose(params.d, 0.2)
    capsys.readouterr()
    bad = tmp_path / "bad.yaml"
    for content in (b"/**:\n  ros__parameters:\n    sigma: 0.1\n\xff\n", b"/**:\n  ros__parameters:\n    d: [0.1\n"):
        bad.write_bytes(content)
        assert main(["run", "--config", str(bad)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and "UTF-8" in lines[0] and "valid YAML" in lines[1] and "line 4" in lines[1]


def test_closed_stdout_is_not_a_traceback(tmp_path):
    cmd = f"{sys.executable} -m quasirigid_sim.cli run --preset case_e --t-end 5 --no-progress | head -c 1"
    out = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "Traceback" not in out.stderr


@pytest.mark.parametrize("workers", [[], ["--workers", "2"]])
def test_ctrl_c_once_every_chunk_is_stored_still_ends_in_success(tmp_path, workers):
    # the store is whole once the last chunk's flags are written: a Ctrl-C while the LocalCluster shuts down
    # (seconds) or the metadata is consolidated used to exit 130, "interrupted ... 4 of 4 chunks stored"
    import os
    import signal

    spec = tmp_path / "s.yaml"
    spec.write_text("base: {preset: case_e, t_end: 5.0}\naxes: {d: [0.1, 0.2, 0.3, 0.4]}\nchunk: 1\n")
    out = tmp_path / "s.zarr"
    exe = Path(sys.executable).parent / "quasirigid-sim"
    proc = subprocess.Popen([str(exe), "sweep", str(spec), "--out", str(out), "--no-progress", *workers],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    flags = out / "completed"
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        if flags.is_dir() and len([f for f in os.listdir(flags) if f[0].isdigit() and "." not in f]) == 4:
            break
        time.sleep(0.002)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and stdout.startswith("wrote "), (proc.returncode, stdout, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


@pytest.mark.parametrize("workers", [[], ["--workers", "2"]])
def test_ctrl_c_after_the_result_is_printed_changes_nothing_and_prints_no_traceback(tmp_path, workers):
    # a SIGINT while the interpreter exits (executors' atexit hooks) used to print a KeyboardInterrupt
    # traceback after "wrote ...", exit 0
    import os
    import signal

    spec = tmp_path / "s.yaml"
    spec.write_text("base: {preset: case_e, t_end: 5.0}\naxes: {d: [0.1, 0.2]}\n")
    exe = Path(sys.executable).parent / "quasirigid-sim"
    proc = subprocess.Popen([str(exe), "sweep", str(spec), "--out", str(tmp_path / "s.zarr"), "--no-progress",
                             *workers], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    line = proc.stdout.readline()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert line.startswith("wrote ") and proc.returncode == 0, (line, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


#: a Ctrl-C arriving while a console script imports its command (the finder raises it there)
CTRL_C_DURING_IMPORT = """
import sys
class CtrlC:
    def find_spec(self, name, path=None, target=None):
        if name == sys.argv[1]:
            raise KeyboardInterrupt
sys.meta_path.insert(0, CtrlC())
from quasirigid_sim import _entry
getattr(_entry, sys.argv[2])()
"""


@pytest.mark.parametrize("module, script, status", [("quasirigid_sim.cli", "quasirigid_sim", 130),
                                                     ("numpy", "quasirigid_sim", 130),
                                                     ("quasirigid_sim.nodes.sim_node", "sim_node", 0),
                                                     ("quasirigid_sim.nodes.recorder_node", "recorder_node", 0)])
def test_ctrl_c_while_a_console_script_imports_its_command_is_its_ctrl_c_status_not_a_traceback(module, script,
                                                                                                 status):
    done = subprocess.run([sys.executable, "-c", CTRL_C_DURING_IMPORT, module, script], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == status and done.stderr == "", done.stderr


def test_a_real_ctrl_c_while_the_executable_imports_the_cli_exits_130_without_a_traceback():
    """A real SIGINT as soon as numpy's library is mapped: the CLI module is being imported (numpy comes with
    it), before cli.main's own handler exists (the 53e0774 executable exited -2 with a traceback here). The
    test above pins the guard itself; this one, that the executable goes through it."""
    import signal

    exe = Path(sys.executable).parent / "quasirigid-sim"
    proc = subprocess.Popen([str(exe), "run", "--preset", "case_e", "--t-end", "100000", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        maps = Path(f"/proc/{proc.pid}/maps")
        deadline = time.monotonic() + 30
        while "_multiarray_umath" not in maps.read_text():
            assert time.monotonic() < deadline, "numpy was never mapped"
            time.sleep(0.002)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 130 and "Traceback" not in err, err
