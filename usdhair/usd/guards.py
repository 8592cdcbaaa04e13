"""Memory and time guards for reading untrusted files (stages and dome textures).

A few kilobytes of USD can claim a billion tokens, a fan-out of tiny layers can compose for
minutes, and a small compressed EXR can decode to gigabytes. Each read of such a file runs
under :func:`guarded`, with these stated defaults (docs/validation.md, "Guards"):

- memory: the process may grow by at most ``USDHAIR_READ_MEMORY`` bytes (default 4G; ``K``,
  ``M``, ``G`` suffixes; 0 turns it off) while the file is read. It is an address-space limit
  (``RLIMIT_AS``) held for the read only, so an allocation past it fails inside the reader
  (USD's crate reader and OpenImageIO report ``bad_alloc`` as an error) and becomes one line;
- time: reading may take at most ``USDHAIR_READ_SECONDS`` seconds (default 120; 0 turns it
  off). C++ code cannot be interrupted from Python, so when the time is up a watchdog writes
  one line naming the file and ends the process: nothing is being written while a file is
  read, so nothing is lost. Turn it off inside an application that must not exit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import threading

from usdhair.errors import UsdHairError

DEFAULT_MEMORY = 4 * 2**30
DEFAULT_SECONDS = 120.0
MEMORY_VARIABLE = "USDHAIR_READ_MEMORY"
SECONDS_VARIABLE = "USDHAIR_READ_SECONDS"
_SUFFIXES = {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}

# The process's stderr as it was at import: readers run with file descriptor 2 silenced
# (usdhair.usd.scene.quiet_usd_stderr), and the time guard's one line must still be seen.
try:
    _TERMINAL_FD = os.dup(2)
except OSError:  # no stderr at all
    _TERMINAL_FD = None


class GuardTripped(UsdHairError):
    """Reading a file needed more memory than its guard allows."""


@dataclasses.dataclass(frozen=True)
class Limits:
    """How much a read may grow the process (bytes) and how long it may take (seconds);
    None turns a guard off."""

    memory: int | None = DEFAULT_MEMORY
    seconds: float | None = DEFAULT_SECONDS

    @classmethod
    def from_environment(cls, environ=None) -> Limits:
        """The defaults, overridden by USDHAIR_READ_MEMORY and USDHAIR_READ_SECONDS."""
        environ = os.environ if environ is None else environ
        memory = _parse_bytes(environ.get(MEMORY_VARIABLE), DEFAULT_MEMORY)
        seconds = _parse_number(environ.get(SECONDS_VARIABLE), SECONDS_VARIABLE, DEFAULT_SECONDS)
        return cls(memory=int(memory) or None, seconds=seconds or None)


def _parse_number(text, name, default):
    if text is None or not text.strip():
        return default
    try:
        value = float(text)
    except ValueError:
        raise UsdHairError(f"{name}={text!r} is not a number") from None
    if not value >= 0:
        raise UsdHairError(f"{name}={text!r} must be 0 (off) or positive")
    return value


def _parse_bytes(text, default):
    if text is None or not text.strip():
        return default
    text = text.strip().upper().removesuffix("B").removesuffix("I")
    scale = _SUFFIXES.get(text[-1:], 1)
    number = text[:-1] if text[-1:] in _SUFFIXES else text
    return _parse_number(number, MEMORY_VARIABLE, default) * scale


def _address_space() -> int | None:
    """The process's current virtual size in bytes (Linux), or None where unknown."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def is_out_of_memory(error: BaseException) -> bool:
    """Whether ``error`` is a reader's allocation failure (what the memory guard causes)."""
    return (
        isinstance(error, MemoryError) or "bad_alloc" in str(error) or "out of memory" in str(error).lower()
    )


@contextlib.contextmanager
def _memory_limit(budget: int | None):
    try:
        import resource
    except ImportError:  # not POSIX: no guard
        yield
        return
    current = _address_space()
    if budget is None or current is None:
        yield
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = current + budget
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    if soft != resource.RLIM_INFINITY and soft <= limit:
        yield  # a stricter limit is already in place
        return
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _timed_out(file: str, what: str, seconds: float, exit_code: int, stderr_fd: int | None) -> None:
    message = (
        f"usdhair: {file}: {what} took longer than {seconds:g} s (the {SECONDS_VARIABLE} "
        "guard; 0 turns it off); stopped, nothing was written\n"
    )
    if stderr_fd is not None:
        os.write(stderr_fd, message.encode(errors="replace"))
    os._exit(exit_code)


@contextlib.contextmanager
def guarded(file: str, what: str, limits: Limits | None = None, *, exit_code: int = 1):
    """Run the block (reading ``file``) under the memory and time guards of ``limits``
    (default: from the environment). An allocation failure inside the block is raised as
    ``GuardTripped`` naming the file; running out of time ends the process (module doc)."""
    limits = Limits.from_environment() if limits is None else limits
    timer = None
    if limits.seconds:
        sys.stderr.flush()
        timer = threading.Timer(
            limits.seconds, _timed_out, (file, what, limits.seconds, exit_code, _TERMINAL_FD)
        )
        timer.daemon = True
        timer.start()
    try:
        with _memory_limit(limits.memory):
            yield
    except Exception as error:
        if limits.memory and is_out_of_memory(error):
            raise GuardTripped(
                f"{what} needs more than {limits.memory / 2**30:g} GiB of memory "
                f"(the {MEMORY_VARIABLE} guard; 0 turns it off)",
                file=file,
            ) from None
        raise
    finally:
        if timer is not None:
            timer.cancel()
            timer.join()
