"""One progress bar for the CLI's long jobs (a run's simulation time, a sweep's points)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``[####    ] done / total unit  elapsed  ETA`` on stderr, only on a terminal."""

    def __init__(self, total: float, unit: str, enabled: bool | None = None) -> None:
        self.total = total
        self.unit = unit
        self.done = 0.0
        self.start = time.monotonic()
        self.enabled = sys.stderr.isatty() if enabled is None else enabled

    def update(self, done: float) -> None:
        """Set how much is done (same unit as ``total``)."""
        self.done = done
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.start
        frac = min(done / self.total, 1.0) if self.total > 0 else 1.0
        eta = f"{elapsed / frac - elapsed:7.1f} s" if frac > 0 else "      ?  "
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r[{bar:<30}] {done:g} / {self.total:g} {self.unit}  {elapsed:7.1f} s  ETA {eta}")
        if frac >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    def add(self, amount: float) -> None:
        """Count ``amount`` more done."""
        self.update(self.done + amount)
