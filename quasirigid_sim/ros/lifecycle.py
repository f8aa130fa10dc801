"""Run a node until Ctrl-C / SIGTERM and shut it down cleanly (exit status)."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..core.parameters import ParameterError


def run_node(make_node: Callable[[], Any], program: str, args: list[str] | None = None) -> int:
    """Spin the node ``make_node()`` builds; 0 on Ctrl-C / SIGTERM, 2 on bad parameters.

    The node's ``close()`` runs before it is destroyed (recordings are finished
    there). The executor is our own and is shut down before the context:
    rclpy's global one is collected at exit and then prints a traceback from
    its guard condition.
    """
    # Python's default SIGINT handler raises KeyboardInterrupt at any bytecode of the main thread,
    # which can tear a write in half (recorder_node writes in its subscription callbacks). This one
    # shuts the context down instead (as rclpy's own handler does, whichever runs first): the
    # executor then stops between callbacks, with every write whole.
    signal.signal(signal.SIGINT, lambda signum, frame: rclpy.try_shutdown())
    try:
        rclpy.init(args=args)
    except Exception as err:   # rcl's own argument parsing: a bad --params-file, a bad --ros-args
        print(f"{program}: error: {_rcl_message(err)}", file=sys.stderr)
        return 2
    node = None
    status = 0
    executor = SingleThreadedExecutor()
    try:
        node = make_node()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, ParameterException) as err:
        print(f"{program}: error: {err}", file=sys.stderr)
        status = 2
    except Exception:
        if rclpy.ok():
            raise
        # the signal shut the context down in the middle of a publish or a take
        # (rclpy then raises RCLError or a bare RuntimeError): a clean stop
    finally:
        if node is not None:
            node.close()
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _rcl_message(err: Exception) -> str:
    """rcl's error text without its C source locations (", at /project/src/...")."""
    text = str(err).split(", at /")[0]
    return text.replace("failed to initialize rcl: ", "")
