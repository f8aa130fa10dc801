"""Outputs are checked before work starts and never overwritten unless asked (CLI, sim_node, recorder_node)."""

from __future__ import annotations

import time

import pytest

from quasirigid_sim import ParameterError
from quasirigid_sim.cli import main
from quasirigid_sim.core.outputs import check_output, open_output

PRECIOUS = b"an earlier recording that must survive\n"


def test_check_output_refuses_existing_files_directories_and_missing_parents(tmp_path):
    existing = tmp_path / "run.mcap"
    existing.write_bytes(PRECIOUS)
    for path, fragment in ((existing, "does not exist yet"), (tmp_path, "not a directory"),
                           (tmp_path / "missing" / "x.mcap", "existing directory"),
                           (existing / "x.mcap", "existing directory"), ("", "a file path")):
        with pytest.raises(ParameterError, match="'record_mcap'") as err:
            check_output("record_mcap", path)
        assert fragment in str(err.value)
    assert check_output("record_mcap", existing, overwrite=True) == existing
    with open_output("record_mcap", existing, overwrite=True) as fh:
        fh.write(b"new")
    assert existing.read_bytes() == b"new"
    with pytest.raises(ParameterError, match="does not exist yet"):
        open_output("record_mcap", existing)


@pytest.mark.parametrize("flag", ["--csv", "--mcap"])
def test_cli_refuses_an_existing_output_before_integrating_and_overwrites_when_asked(tmp_path, capsys, flag):
    target = tmp_path / "out.file"
    target.write_bytes(PRECIOUS)
    start = time.monotonic()
    assert main(["run", "--preset", "case_e", "--t-end", "300", flag, str(target), "--no-progress"]) == 2
    assert time.monotonic() - start < 5.0     # refused before the run, not after it
    assert target.read_bytes() == PRECIOUS
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and flag.lstrip("-") in err and "--overwrite" in err
    assert main(["run", "--preset", "case_e", "--t-end", "2", flag, str(target), "--overwrite",
                 "--no-progress"]) == 0
    assert target.read_bytes() != PRECIOUS


def test_cli_checks_every_output_path_before_integrating(tmp_path, capsys):
    cases = [["--csv", str(tmp_path / "missing" / "x.csv"), "--mcap", str(tmp_path / "ok.mcap")],
             ["--csv", str(tmp_path)], ["--csv", str(tmp_path / "same"), "--mcap", str(tmp_path / "same")]]
    for extra in cases:
        assert main(["run", "--preset", "case_e", "--t-end", "300", *extra]) == 2
    assert not (tmp_path / "ok.mcap").exists()   # the good path is not written when the other is bad
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3 and "existing directory" in lines[0] and "not a directory" in lines[1]
    assert "other than --csv" in lines[2]


def test_cli_refuses_a_stored_run_too_large_with_the_limit_stated(capsys):
    assert main(["run", "--t-end", "1e9"]) == 2
    assert main(["run", "--t-end", "1", "--dt-out", "1e-9"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all("'dt_out'" in line and "10,000,000 samples" in line for line in lines)


@pytest.mark.ros
@pytest.mark.parametrize("extra", [{}, {"rerun": "bogus"}, {"rerun": "bogus", "overwrite": True}])
def test_sim_node_start_refused_leaves_an_existing_recording_untouched(start_node, tmp_path, extra):
    existing = tmp_path / "ex.mcap"
    existing.write_bytes(PRECIOUS)
    node = start_node({"record_mcap": str(existing), **extra})
    node.proc.wait(30)
    assert node.proc.returncode == 2, node.log()
    assert existing.read_bytes() == PRECIOUS
    log = node.log()
    assert "Traceback" not in log and ("'rerun'" in log if extra else "'record_mcap'" in log)


@pytest.mark.ros
def test_sim_node_refuses_outputs_in_missing_directories_without_creating_anything(start_node, tmp_path):
    fresh = tmp_path / "fresh.mcap"
    for params in ({"record_mcap": str(tmp_path / "no" / "x.mcap")},
                   {"record_mcap": str(fresh), "rerun": f"save:{tmp_path / 'no' / 'x.rrd'}"}):
        node = start_node(params)
        node.proc.wait(30)
        assert node.proc.returncode == 2, node.log()
        assert "existing directory" in node.log() and "Traceback" not in node.log()
    assert not fresh.exists()


@pytest.mark.ros
def test_recorder_node_refuses_an_existing_output(start_node, tmp_path):
    existing = tmp_path / "rec.mcap"
    existing.write_bytes(PRECIOUS)
    node = start_node({"output": str(existing)}, executable="recorder_node")
    node.proc.wait(30)
    assert node.proc.returncode == 2, node.log()
    assert existing.read_bytes() == PRECIOUS and "'output'" in node.log() and "Traceback" not in node.log()


@pytest.mark.ros
@pytest.mark.parametrize("content", [b"/**:\n  ros__parameters:\n    d: [0.1\n",
                                     b"/**:\n  ros__parameters:\n    d: 0.1\n\xff\xfe\n", None])
def test_sim_node_bad_params_file_is_one_line_and_exit_2(start_node, tmp_path, content):
    path = tmp_path / "params.yaml"
    if content is not None:
        path.write_bytes(content)
    node = start_node(params_file=path)
    node.proc.wait(30)
    log = node.log()
    assert node.proc.returncode == 2, log
    ours = [line for line in log.splitlines() if line.startswith("sim_node: error:")]
    # (rcl itself logs one "[ERROR] ... Failed to parse global arguments" line first, from C)
    assert "Traceback" not in log and len(ours) == 1 and "params file" in ours[0] and str(path) in ours[0]
