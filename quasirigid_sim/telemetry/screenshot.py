"""Headless screenshots of a rerun recording at chosen simulation times.

Starts the real viewer binary headless, bound to 127.0.0.1, on Mesa's
software Vulkan (``WGPU_BACKEND=vulkan``; needs ``mesa-vulkan-drivers``),
opens the recording, moves the time cursor and saves PNGs. The viewer is
ended by its own pid.
"""

from __future__ import annotations

import os
import socket
import subprocess
import time
from pathlib import Path

from .rerun_layout import TIMELINE
from .rerun_viewer import disable_analytics, viewer_binary


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshots(rrd: Path, times: list[float], outputs: list[Path], window_size: str = "1280x720",
                settle: float = 1.0, timeout: float = 30.0) -> list[Path]:
    """Save one PNG per time in ``times`` (simulation seconds) of ``rrd``."""
    from rerun.experimental import ViewerClient

    disable_analytics()
    port = _free_port()
    env = {**os.environ, "WGPU_BACKEND": os.environ.get("WGPU_BACKEND", "vulkan")}
    viewer = subprocess.Popen([viewer_binary(), "--bind", "127.0.0.1", "--port", str(port), "--headless",
                               "--window-size", window_size], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        client = None
        deadline = time.monotonic() + timeout
        while client is None:
            try:
                candidate = ViewerClient(f"rerun+http://127.0.0.1:{port}/proxy")
                candidate.get_state()
                client = candidate
            except Exception:
                if time.monotonic() > deadline or viewer.poll() is not None:
                    raise RuntimeError("the headless rerun viewer did not start (is mesa-vulkan-drivers "
                                       "installed? scripts/setup_system.sh)") from None
                time.sleep(0.2)
        client.open(str(Path(rrd).resolve()))
        time.sleep(2 * settle)
        for t, out in zip(times, outputs, strict=True):
            Path(out).parent.mkdir(parents=True, exist_ok=True)
            client.set_time(TIMELINE, duration=float(t), play_state="paused")
            time.sleep(settle)
            client.save_screenshot(str(out))
    finally:
        if viewer.poll() is None:
            viewer.terminate()
            try:
                viewer.wait(5)
            except subprocess.TimeoutExpired:
                viewer.kill()
                viewer.wait(5)
    return [Path(o) for o in outputs]
