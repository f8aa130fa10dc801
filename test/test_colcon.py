"""colcon build in a temporary workspace, then the look-up `ros2 run` does."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
PACKAGE_FILES = ("package.xml", "setup.py", "setup.cfg", "resource", "quasirigid_sim", "config")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "quasirigid_sim"
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(source, src / name)
    venv_bin = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{venv_bin}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run([str(venv_bin / "colcon"), "build", "--base-paths", "src"], cwd=ws, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws / "install" / "quasirigid_sim"


def test_colcon_layout_has_the_ament_marker_presets_and_executable(colcon_install):
    prefix = colcon_install
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "quasirigid_sim").is_file()
    assert (prefix / "share" / "quasirigid_sim" / "package.xml").is_file()
    assert (prefix / "share" / "quasirigid_sim" / "config" / "case_e.yaml").is_file()
    exe = prefix / "lib" / "quasirigid_sim" / "sim_node"
    assert exe.is_file() and os.access(exe, os.X_OK)


def test_ros2_run_lookup_finds_and_runs_sim_node(colcon_install, probe):
    # exactly what `ros2 run quasirigid_sim sim_node` does: package prefix from
    # the ament index, then the executable named sim_node under lib/<pkg>/
    env = {**os.environ, "AMENT_PREFIX_PATH": f"{colcon_install}{os.pathsep}{sys.prefix}"}
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = f"{site}{os.pathsep}{env.get('PYTHONPATH', '')}"
    lookup = subprocess.run(
        [sys.executable, "-c", "from ament_index_python.packages import get_package_prefix;"
         "print(get_package_prefix('quasirigid_sim'))"],
        env=env, capture_output=True, text=True, timeout=60, check=True)
    prefix = Path(lookup.stdout.strip())
    assert prefix == colcon_install
    exe = prefix / "lib" / "quasirigid_sim" / "sim_node"
    proc = subprocess.Popen([str(exe), "--ros-args", "-p", "real_time_factor:=5.0"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        from ros_support import spin_until
        from rosgraph_msgs.msg import Clock

        got = []
        probe.create_subscription(Clock, "/clock", got.append, 10)
        # a fresh install compiles the core's kernels on its first start (~15 s of CPU, more under load)
        assert spin_until(probe, lambda: len(got) > 10, 120.0, probe.executor_for_test)
        # it runs from the colcon install, not from the source tree
        where = subprocess.run([sys.executable, "-c", "import quasirigid_sim, sys; print(quasirigid_sim.__file__)"],
                               env=env, capture_output=True, text=True, timeout=60, cwd="/", check=True)
        assert str(colcon_install) in where.stdout
    finally:
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0, out
