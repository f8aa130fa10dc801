"""The rerun viewer process and recording streams: loopback only, analytics off."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

from .rerun_layout import APP_ID, blueprint

DEFAULT_GRPC = "rerun+http://127.0.0.1:9876/proxy"


def disable_analytics() -> None:
    """rerun's analytics off for this process and its children (unless already set)."""
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")


def viewer_binary() -> str:
    """The real rerun viewer binary (not the venv wrapper, which spawns a child)."""
    try:
        import rerun_cli

        candidate = Path(rerun_cli.__file__).parent / "rerun"
        if candidate.is_file():
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if not found:
        raise FileNotFoundError("rerun viewer binary not found (pip install rerun-sdk)")
    return found


def spawn_viewer(port: int = 9876) -> subprocess.Popen:
    """A local viewer bound to 127.0.0.1 only (rr.spawn would listen on every interface)."""
    disable_analytics()
    proc = subprocess.Popen([viewer_binary(), "--bind", "127.0.0.1", "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    return proc


def new_recording(rrd: Path | None = None, connect: str | None = None) -> Any:
    """A rerun recording stream with the blueprint, saving and/or connecting."""
    disable_analytics()
    import rerun as rr

    rec = rr.RecordingStream(APP_ID)
    if rrd is not None:
        rec.save(str(rrd), default_blueprint=blueprint())
    elif connect is not None:
        rec.connect_grpc(connect, default_blueprint=blueprint())
    return rec
