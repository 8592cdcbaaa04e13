"""Where numba keeps usdhair's compiled kernels: a directory named after our sources.

numba's on-disk cache (``@njit(cache=True)``) checks only the source file of the function
it compiled, not the modules whose njit functions that one inlines: editing
``shading/artist.py`` leaves the cached table kernels of ``shading/dual_tables.py`` on the
old lobes (numba issues #1833, #9483). So the cache directory is keyed by a hash of every
usdhair module that imports numba and of everything in shading/: any edit to one of them
starts a fresh cache, and no kernel can outlive the code it inlined. Set before numba
compiles anything (``usdhair/__init__`` imports this first); cache directories of other sources are removed
once they have gone unused for an hour, but only those this module created (they hold the
stamp file ``STAMP``): a user's directory that merely has a 16-hex-digit name is never touched.

``USDHAIR_NUMBA_CACHE`` (or ``NUMBA_CACHE_DIR``) chooses the parent directory; the default
is ``usdhair/__pycache__/numba``.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import re
import shutil
import sys
import tempfile
import time

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parent
BASE_ENV = "USDHAIR_NUMBA_CACHE"
_KEY = re.compile(r"[0-9a-f]{16}")
# Top-level imports only: a function that imports numba to size its thread pool compiles nothing.
_USES_NUMBA = re.compile(rb"^(?:from numba\b|import numba\b)", re.MULTILINE)


def sources_key(root: pathlib.Path = PACKAGE_ROOT) -> str:
    """16 hex digits from the path and bytes of every module under ``root`` that imports
    numba, and of everything in shading/ (constants such as layout.py's columns are frozen
    into the kernels); a module that feeds no kernel cannot make one stale."""
    digest = hashlib.sha1(sys.version.encode())
    for path in sorted(root.rglob("*.py")):
        data = path.read_bytes()
        if _USES_NUMBA.search(data) or path.parent.name == "shading":
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(data)
    return digest.hexdigest()[:16]


def cache_dir(root: pathlib.Path = PACKAGE_ROOT) -> pathlib.Path:
    base = os.environ.get(BASE_ENV) or os.environ.get("NUMBA_CACHE_DIR")
    base = pathlib.Path(base) if base else root / "__pycache__" / "numba"
    return base / sources_key(root)


STALE_AFTER_SECONDS = 3600.0
STAMP = ".usdhair-numba-cache"  # written into every cache directory this module creates


def _ours(directory: pathlib.Path) -> bool:
    stamp = directory / STAMP
    return (
        _KEY.fullmatch(directory.name) is not None
        and not directory.is_symlink()
        and directory.is_dir()
        and stamp.is_file()
        and not stamp.is_symlink()
    )


def _remove_stale(directory: pathlib.Path) -> None:
    """Drop the cache directories of earlier sources that we created (stamped) and that
    went untouched for an hour: a process still running older sources may be writing to
    its own."""
    now = time.time()
    try:
        for sibling in directory.parent.iterdir():
            if (
                sibling != directory
                and _ours(sibling)
                and now - sibling.stat().st_mtime > STALE_AFTER_SECONDS
            ):
                shutil.rmtree(sibling, ignore_errors=True)
    except OSError:
        pass


def _create(directory: pathlib.Path) -> bool:
    """Create the cache directory with its stamp; False if it cannot be written."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        (directory / STAMP).write_text("numba cache directory created by usdhair (usdhair/numba_cache.py)\n")
        with tempfile.TemporaryFile(dir=directory):
            return True
    except OSError:
        return False


def configure() -> pathlib.Path:
    """Point numba at this sources' cache directory (idempotent); returns it.

    A read-only install (site-packages owned by root) falls back to the user's cache
    directory, still keyed: numba would otherwise fall back to its own, unkeyed one."""
    directory = cache_dir()
    fresh = not directory.exists()
    if fresh and not _create(directory):
        user = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache")
        directory = user / "usdhair" / "numba" / directory.name
        fresh = not directory.exists()
        if fresh:
            _create(directory)
    if fresh:
        _remove_stale(directory)
    else:
        try:  # in use: keeps other versions' cleanup (an hour unused) away from it
            os.utime(directory)
        except OSError:
            pass
    # Children (tests, CLI subprocesses) must derive the same directory, not nest in it.
    os.environ.setdefault(BASE_ENV, str(directory.parent))
    os.environ["NUMBA_CACHE_DIR"] = str(directory)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba already imported: its config read the old value
        config.CACHE_DIR = str(directory)
    return directory


# A kernel every render compiles (the camera rays' closest-hit loop): its index file in the
# cache says the renderer's kernels were compiled for these sources.
_SENTINEL = "trace._primary_kernel-*.nbi"


def kernels_cached(directory: pathlib.Path | None = None) -> bool:
    """Whether the renderer's kernels are already compiled into this sources' cache."""
    directory = pathlib.Path(directory or os.environ.get("NUMBA_CACHE_DIR") or cache_dir())
    try:
        return any(directory.glob(f"*/{_SENTINEL}")) or any(directory.glob(_SENTINEL))
    except OSError:
        return False


def first_run_notice(stream) -> bool:
    """One line on ``stream`` (a terminal only: logs and pipes stay as they were) when the
    kernels must be compiled first; returns whether it was written."""
    isatty = getattr(stream, "isatty", None)
    if kernels_cached() or not (isatty and isatty()):
        return False
    directory = os.environ.get("NUMBA_CACHE_DIR") or cache_dir()
    stream.write(
        "usdhair: compiling the renderer's kernels for this version, once "
        f"(1-2 minutes on 2 cores; kept in {directory})\n"
    )
    stream.flush()
    return True
