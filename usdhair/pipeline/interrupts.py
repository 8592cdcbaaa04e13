"""A Ctrl-C that cannot be lost while a render runs.

USD swallows a KeyboardInterrupt raised while its C++ imports a Python module (``pxr.UsdShade``
as a stage opens), and the render then ran on for as long as its samples took. ``CTRL_C``
remembers the signal and :meth:`CtrlC.check` raises it again at the next safe point (after the
stage opens, after the sync, after every pass). It is disarmed before publishing, whose own
guard takes over (rendering/publish.py). Where the interrupt lands in a callback that
cannot raise (numba's compiler calls back into Python through ctypes), Python would print it
as an ignored exception with a traceback; while armed, those ignored KeyboardInterrupts are
dropped silently, since :meth:`CtrlC.check` raises them again. Where a library turns the
interrupt into another error (numba's compiler, stopped mid-compile, fails later with "no
compiled object yet"), :meth:`CtrlC.errors_are_interrupts` makes that error the Ctrl-C again.
"""

from __future__ import annotations

import contextlib
import signal
import sys


class CtrlC:
    def __init__(self):
        self.caught = False
        self.previous = None
        self.previous_hook = None

    def arm(self):
        if self.previous is not None:
            return  # already armed: keep a Ctrl-C it caught for the next check
        self.caught = False
        try:
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not ignored
                self.previous = signal.signal(signal.SIGINT, self._handle)
                self.previous_hook, sys.unraisablehook = sys.unraisablehook, self._unraisable
        except ValueError:  # not the main thread
            pass

    def _handle(self, signum, frame):
        self.caught = True
        raise KeyboardInterrupt

    def _unraisable(self, unraisable):
        if self.caught and isinstance(unraisable.exc_value, KeyboardInterrupt):
            return  # remembered: check() raises it at the next safe point
        (self.previous_hook or sys.__unraisablehook__)(unraisable)

    def check(self):
        if self.caught:
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def errors_are_interrupts(self):
        """Inside, an exception raised after a caught Ctrl-C becomes a KeyboardInterrupt."""
        try:
            yield
        except Exception as error:
            if self.caught:
                raise KeyboardInterrupt from error
            raise

    def release(self):
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
            self.previous = None
        if self.previous_hook is not None:
            sys.unraisablehook, self.previous_hook = self.previous_hook, None

    def forget(self):
        """The command is over: a Ctrl-C it caught says nothing about the next one."""
        self.caught = False

    def disarm(self):
        self.release()
        self.check()


CTRL_C = CtrlC()
