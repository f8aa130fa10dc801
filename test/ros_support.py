"""Helpers for tests that run real DDS between processes.

Every ROS process here uses localhost discovery and a private domain; the
fixtures in conftest.py refuse to start ROS without
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

VENV_BIN = Path(sys.executable).parent


def node_command(executable: str = "sim_node", params: dict | None = None,
                 params_file: str | None = None) -> list[str]:
    cmd = [str(VENV_BIN / executable), "--ros-args"]
    if params_file:
        cmd += ["--params-file", str(params_file)]
    for key, value in (params or {}).items():
        cmd += ["-p", f"{key}:={ros_literal(value)}"]
    return cmd


def ros_literal(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(ros_literal(float(v)) for v in value) + "]"
    return str(value)


class NodeProcess:
    """A node started as a subprocess, stopped by its own pid at teardown."""

    def __init__(self, cmd: list[str], log_path: Path) -> None:
        self.log_path = log_path
        self._log = open(log_path, "w")
        env = {**os.environ, "RCUTILS_LOGGING_BUFFERED_STREAM": "0", "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, env=env)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()


def spin_until(node, predicate, timeout: float, executor=None) -> bool:
    """Spin ``node`` until ``predicate()`` is true or ``timeout`` seconds pass."""
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if executor is not None:
            executor.spin_once(timeout_sec=0.05)
        else:
            rclpy.spin_once(node, timeout_sec=0.05, executor=None)
    return predicate()


def parameter_client(node, target: str = "/quasirigid_sim"):
    """One AsyncParameterClient per probe node and target, services waited for.

    Not one per request: every client adds six service clients to the probe's wait set, which
    the executor rebuilds on each spin (300 of them made a probe use most of a core).
    """
    from rclpy.parameter_client import AsyncParameterClient

    clients = node.__dict__.setdefault("parameter_clients_for_test", {})
    if target not in clients:
        clients[target] = AsyncParameterClient(node, target)
    assert clients[target].wait_for_services(timeout_sec=10.0)
    return clients[target]


def service_client(node, srv_type, name: str):
    """One service client per probe node and service (see parameter_client), service waited for."""
    clients = node.__dict__.setdefault("service_clients_for_test", {})
    if name not in clients:
        clients[name] = node.create_client(srv_type, name)
    assert clients[name].wait_for_service(timeout_sec=10.0)
    return clients[name]


def wait_for(node, future, timeout: float = 10.0):
    """Spin ``node``'s test executor until ``future`` is done; its result."""
    assert spin_until(node, future.done, timeout, node.executor_for_test), "no answer"
    return future.result()


def ros2param_dump(node, target: str = "/quasirigid_sim") -> dict:
    """What ``ros2 param dump TARGET`` prints, as a dict, from the target's own parameter services.

    As ros2param does it (jazzy): list_parameters, get_parameters of the sorted names,
    ``parameter_value_to_python`` per value (NOT_SET → None), names split at '.' into nested
    mappings, under ``{node full name: {ros__parameters: ...}}``.
    """
    from rclpy.parameter import PARAMETER_SEPARATOR_STRING, parameter_value_to_python

    client = parameter_client(node, target)
    names = sorted(wait_for(node, client.list_parameters()).result.names)
    values = wait_for(node, client.get_parameters(names)).values
    parameters: dict = {}
    for name, value in zip(names, values, strict=True):
        *groups, leaf = name.split(PARAMETER_SEPARATOR_STRING)
        where = parameters
        for group in groups:
            where = where.setdefault(group, {})
        where[leaf] = parameter_value_to_python(value)
    return {target: {"ros__parameters": parameters}}


def write_dump(dump: dict, path: Path) -> str:
    """The dump as ``ros2 param dump`` writes it (``yaml.dump``, block style); its text."""
    import yaml

    text = yaml.dump(dump, default_flow_style=False)
    path.write_text(text)
    return text


def ros2param_load(node, path: Path, target: str = "/quasirigid_sim") -> list[tuple[str, object, object]]:
    """What ``ros2 param load TARGET FILE`` does (jazzy): (name, value sent, result) per parameter.

    ``AsyncParameterClient.load_parameter_file``: every value re-read from its ``str()`` by PyYAML,
    sent in one set_parameters request (each parameter set on its own, as the service does).
    """
    from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python

    client = parameter_client(node, target)
    sent = list(parameter_dict_from_yaml_file(str(path)).values())
    results = wait_for(node, client.load_parameter_file(str(path))).results
    assert len(results) == len(sent)
    return [(p.name, parameter_value_to_python(p.value), r) for p, r in zip(sent, results, strict=True)]
