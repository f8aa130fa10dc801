"""Shared fixtures. Test modules that start ROS use the `ros_env` fixture."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from quasirigid_sim import SimParameters  # noqa: E402


@pytest.fixture
def case_params():
    """Parameters of the source's cases with the presets' explicit tilt (the core's default Λ(0))."""

    def make(case: str, **extra) -> SimParameters:
        base = {
            "a": dict(model="euler", d=0.0, gamma=0.0),
            "b": dict(d=0.0, gamma=0.0),
            "c": dict(d=0.0, gamma=0.05),
            "d": dict(d=0.1, gamma=0.0),
            "e": dict(d=0.1, gamma=0.05),
        }[case]
        return SimParameters(**{**base, **extra})

    return make


def pytest_configure(config):
    """Children get a terminal's Ctrl-C even when pytest runs as a background job.

    A shell starts a background job with SIGINT ignored, and children inherit an ignored signal:
    the tests that send SIGINT to a node or a sweep would then see it ignored. A handled signal is
    reset to the default on exec, so handling it here gives every child the default.
    """
    import signal

    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config, items):
    """Subprocess ROS tests are slow too: `pytest -m "not slow"` is the quick in-process subset."""
    for item in items:
        if item.get_closest_marker("ros"):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def ros_domain(tmp_path_factory):
    """A private DDS domain on localhost; refuses to run ROS otherwise."""
    import os

    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        pytest.fail("refusing to start ROS: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is not set "
                    "(run the tests with scripts/test.sh)", pytrace=False)
    domain = os.environ.get("QUASIRIGID_TEST_DOMAIN") or str(30 + os.getpid() % 60)
    os.environ["ROS_DOMAIN_ID"] = domain
    os.environ.setdefault("ROS_LOG_DIR", str(tmp_path_factory.mktemp("ros-log")))
    return int(domain)


@pytest.fixture(scope="session")
def ros_context(ros_domain):
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def _probe(context, name: str):
    """A node in the test process, with its own executor (``executor_for_test``)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    node.executor_for_test = executor
    yield node
    executor.remove_node(node)
    node.destroy_node()


@pytest.fixture
def probe(ros_context):
    """A node in the test process, with its own executor."""
    yield from _probe(ros_context, "test_probe")


@pytest.fixture(scope="module")
def module_probe(ros_context):
    """A probe node shared by the tests of one module (with ``module_start_node``)."""
    yield from _probe(ros_context, "test_module_probe")


@contextlib.contextmanager
def _node_starter(log_dir: Path):
    from ros_support import NodeProcess, node_command

    started = []

    def start(params=None, executable="sim_node", params_file=None):
        proc = NodeProcess(node_command(executable, params, params_file),
                           log_dir / f"{executable}-{len(started)}.log")
        started.append(proc)
        return proc

    try:
        yield start
    finally:
        for proc in started:
            proc.stop()


@pytest.fixture
def start_node(ros_domain, tmp_path):
    """Start sim_node (or another executable) as a subprocess; stopped at teardown."""
    with _node_starter(tmp_path) as start:
        yield start


@pytest.fixture(scope="module")
def module_start_node(ros_domain, tmp_path_factory):
    """``start_node`` for a node the tests of one module share (stopped after the module)."""
    with _node_starter(tmp_path_factory.mktemp("nodes")) as start:
        yield start
