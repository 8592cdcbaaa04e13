"""Render progress on stderr: a redrawn bar on a terminal, plain periodic lines otherwise
(a log file, a farm's capture), none at ``-v 0`` or with ``--json``. Both are called as
``progress(done, total)`` after every pass, and with ``done == 0`` before the first."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """A one-line progress bar, redrawn after every pass (for a terminal)."""

    def __init__(self, stream):
        self.stream = stream
        self.start = time.perf_counter()

    def __call__(self, done, total):
        if done == 0:  # the first pass starts: time (and the ETA) from here
            self.start = time.perf_counter()
        width = 30
        filled = int(width * done / total)
        elapsed = time.perf_counter() - self.start
        self.stream.write(
            f"\rrendering [{'#' * filled}{'.' * (width - filled)}] "
            f"{done}/{total} samples {elapsed:6.1f}s{_eta(elapsed, done, total):<18}"
        )
        if done == total:
            self.stream.write("\n")
        self.stream.flush()


class ProgressLines:
    """Plain progress lines for a log file or a farm's capture (no terminal): one before
    the first pass, then one every ``period`` seconds at most."""

    def __init__(self, stream, period=10.0):
        self.stream = stream
        self.period = period
        self.start = time.perf_counter()
        self.last = None

    def __call__(self, done, total):
        now = time.perf_counter()
        if done == 0:  # the first pass starts: time (and the ETA) from here
            self.start = now
        if self.last is not None and now - self.last < self.period and done != 0:
            return
        self.last = now
        elapsed = now - self.start
        state = "starting" if done == 0 else f"{elapsed:.1f} s elapsed{_eta(elapsed, done, total)}"
        self.stream.write(f"usdhair: {done}/{total} samples, {state}\n")
        self.stream.flush()


def _eta(elapsed, done, total):
    if done == 0 or done == total:
        return ""
    return f", ETA {elapsed / done * (total - done):.1f} s"


def for_args(args):
    """A bar on a terminal, plain periodic lines otherwise; none for -v 0 or --json."""
    if args.json or args.verbose == 0:
        return None
    return ProgressBar(sys.stderr) if sys.stderr.isatty() else ProgressLines(sys.stderr)
