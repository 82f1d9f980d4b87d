"""Progress of long work where no terminal draws a bar: a line at most once a minute in a log file.

rich draws its bar on a terminal; under nohup, a batch job or CI its output only reaches the log when
the bar ends, so an hour-long MPM evaluation looked dead until it finished. ``LogProgress`` is the
callback a loop advances by the work it did (robot-seconds, rollouts); it prints how far, how long so
far and how long left, flushed, at most every ``every_s`` seconds and once at the end.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time


class LogProgress:
    def __init__(self, what: str, total: float, unit: str, every_s: float = 60.0, stream=None):
        self.what, self.total, self.unit, self.every_s = what, float(total), unit, float(every_s)
        self.stream = stream if stream is not None else sys.stdout
        self.done = 0.0
        self.t0 = self.last = time.monotonic()

    def __call__(self, amount: float) -> None:
        self.done += float(amount)
        now = time.monotonic()
        if now - self.last >= self.every_s or self.done >= self.total * (1 - 1e-9):  # sums of steps round
            self.last = now
            self.stream.write(self.line(now - self.t0) + "\n")
            self.stream.flush()

    def line(self, elapsed: float) -> str:
        frac = self.done / self.total if self.total > 0 else 1.0
        left = max(0.0, elapsed * (1 - frac) / frac) if frac > 0 else float("nan")  # no "-0 s" at the end
        return (f"{self.what}: {self.done:.1f}/{self.total:.1f} {self.unit} ({100 * frac:.0f} %), "
                f"{elapsed:.0f} s so far, about {left:.0f} s left")


def on_terminal(stream=None) -> bool:
    """Whether a rich bar would be seen as it runs (the stream is a terminal)."""
    s = stream if stream is not None else sys.stdout
    return bool(getattr(s, "isatty", lambda: False)())


@contextlib.contextmanager
def stop_requests(on_signal):
    """Within the block SIGTERM and SIGINT call ``on_signal(signum)`` instead of stopping the process (so that a
    long loop can stop after its current step and keep what it did); the previous handlers come back after it.
    Outside the main thread (where Python cannot set handlers) nothing changes."""
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            old[sig] = signal.signal(sig, lambda signum, frame: on_signal(signum))
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
