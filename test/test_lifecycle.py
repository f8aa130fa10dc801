"""The nodes' SIGINT handler, held to the deadlock it replaced (no DDS traffic needed)."""

import os
import subprocess
import sys

import pytest

# Reproduces the race deterministically: the handler runs while the main thread holds the
# context's lock, as it does when SIGINT lands inside Context.ok() (the executor calls it on
# every spin). The old handler (rclpy.try_shutdown in the main thread) hangs here for ever.
SCRIPT = """
import rclpy
from quasirigid_sim.ros.lifecycle import request_shutdown
rclpy.init()
context = rclpy.get_default_context()
with context._lock:
    request_shutdown()
import time
deadline = time.monotonic() + 10
while context.ok() and time.monotonic() < deadline:
    time.sleep(0.01)
print("ok" if not context.ok() else "still running")
"""


@pytest.mark.ros
def test_sigint_handler_inside_context_lock_shuts_down_without_deadlock(ros_domain):
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=os.environ, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok", done.stdout + done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.ros
def test_sigint_before_rclpy_init_is_quiet(ros_domain):
    script = ("from quasirigid_sim.ros.lifecycle import request_shutdown, _stop_requested\n"
              "import time\nrequest_shutdown(); time.sleep(0.5); print(_stop_requested.is_set())\n")
    done = subprocess.run([sys.executable, "-c", script], env=os.environ, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stdout + done.stderr
    assert done.stderr == ""
