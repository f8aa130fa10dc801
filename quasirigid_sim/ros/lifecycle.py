"""Run a node until Ctrl-C / SIGTERM and shut it down cleanly (exit status)."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from ..core.parameters import ParameterError

_stop_requested = threading.Event()


def request_shutdown(signum: int = signal.SIGINT, frame: Any = None) -> None:
    """SIGINT handler: shut the default context down from another thread.

    Python's default handler raises KeyboardInterrupt at any bytecode of the
    main thread, which can tear a write in half (recorder_node writes in its
    subscription callbacks). Shutting down here instead stops the executor
    between callbacks, every write whole. Not in this thread: a Python signal
    handler runs in the main thread between bytecodes, possibly while
    ``Context.ok()`` holds the context's non-reentrant lock, which
    ``try_shutdown`` takes too (a deadlock, seen as a recorder that ignored
    Ctrl-C under load).
    """
    _stop_requested.set()
    threading.Thread(target=_shutdown_quietly, name="sigint-shutdown", daemon=True).start()


def _shutdown_quietly() -> None:
    try:
        rclpy.try_shutdown()
    except Exception:   # before rclpy.init there is no context yet: run_node checks the flag after it
        pass


def run_node(make_node: Callable[[], Any], program: str, args: list[str] | None = None) -> int:
    """Spin the node ``make_node()`` builds; 0 on Ctrl-C / SIGTERM, 2 on bad parameters.

    The node's ``close()`` runs before it is destroyed (recordings are finished
    there). The executor is our own and is shut down before the context:
    rclpy's global one is collected at exit and then prints a traceback from
    its guard condition.
    """
    signal.signal(signal.SIGINT, request_shutdown)
    try:
        rclpy.init(args=args)
    except Exception as err:   # rcl's own argument parsing: a bad --params-file, a bad --ros-args
        print(f"{program}: error: {_rcl_message(err)}", file=sys.stderr)
        return 2
    if _stop_requested.is_set():
        rclpy.try_shutdown()
        return 0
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
