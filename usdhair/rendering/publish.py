"""Putting finished files in place so that nothing good is ever lost.

Every file is written to a hidden temporary beside its target, flushed to disk (fsync),
checked (not empty, and read back by the caller's ``verify``), and only then renamed over
the target. Several files (an EXR and its PNG preview) are published together, all or
none, under an advisory lock file beside the first target, so a pair always comes from one
render. SIGINT, SIGTERM and SIGHUP are caught while a temporary exists: before the renames
they abort the write (temporaries removed, targets untouched), during the renames they are
held until the files are in place. docs/rendering.md ("Outputs") describes the guarantees.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import secrets
import signal
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from typing import NamedTuple

from usdhair import errors

# Errors that mean the bytes did not reach the disk, not that the path is wrong.
_STORAGE_ERRNOS = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EIO}
_CAUGHT_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class OutputError(errors.OutputError, OSError):
    """A file could not be written to ``path``; ``reason`` says why. Reported by the
    command line as one line (``<path>: cannot write: <reason>``), exit code 2. Also an
    OSError, as the failed file operation underneath it was."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path = os.fspath(path)
        self.reason = reason
        super().__init__(f"cannot write: {reason}", file=self.path)


class WriteFailed(OutputError):
    """The file was being written and the write failed (full disk, file-size limit, I/O
    error, a read-back that does not match): the render itself failed, exit code 1."""


class Interrupted(KeyboardInterrupt):
    """A signal arrived while files were being written; ``state`` says exactly which
    files exist afterwards. A KeyboardInterrupt, so ``except Exception`` never eats it."""

    def __init__(self, signum: int, state: str):
        self.signum = signum
        self.state = state
        super().__init__(f"{signal.Signals(signum).name}: {state}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class FileWrite(NamedTuple):
    """One file to publish: ``write(tmp)`` creates it at the temporary path ``tmp`` (whose
    name ends in ``suffix``, so format libraries recognise it); ``verify(tmp)`` raises if
    what reached the disk is not what was meant."""

    target: str
    write: Callable[[str], None]
    suffix: str
    verify: Callable[[str], None] | None = None


class Published(NamedTuple):
    """What :func:`publish_files` left behind: the targets now in place, the signal that
    arrived while they were being renamed (0: none), files it could not remove."""

    targets: list[str]
    signum: int
    leftovers: list[str]


# --------------------------------------------------------------------------- checks


def check_target(path: str, *, suffixes: Sequence[str] = ()) -> None:
    """Raise OutputError before any work is spent when ``path`` cannot be published: a
    wrong suffix, a directory, a directory that cannot be created, written, or that takes
    new files but will not let them be removed again (the temporaries would stay)."""
    if suffixes and os.path.splitext(path)[1].lower() not in suffixes:
        raise OutputError(path, f"the file name must end in {' or '.join(suffixes)}")
    if os.path.isdir(path):
        raise OutputError(path, "it is a directory")
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):  # the nearest ancestor that exists must take new files
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputError(path, f"cannot create its directory: {parent!r} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(path, f"directory {parent!r} is not writable")
    _probe_removal(path, parent)


def _probe_removal(path: str, directory: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".usdhair-probe-", dir=directory)
    except OSError as error:
        raise OutputError(path, f"cannot create a file in {directory!r}: {error.strerror}") from None
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError as error:
        raise OutputError(
            path,
            f"{directory!r} takes new files but does not let them be removed "
            f"({error.strerror}); the empty file {probe!r} is left there",
        ) from None


def refuse_inputs(path: str, inputs: Sequence[str], what: str) -> None:
    """Raise OutputError when ``path`` is one of ``inputs`` (the stage's layers, its
    textures, another output): writing ``what`` there would destroy it."""
    for source in inputs:
        if source and _same_file(path, source):
            raise OutputError(
                path, f"the {what} would overwrite {source!r}, an input or output of this render"
            )


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one does not exist yet: compare where they would be
        return os.path.realpath(a) == os.path.realpath(b)


def make_directory_for(path: str) -> None:
    directory = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as error:
        raise OutputError(path, f"cannot create directory {directory!r}: {error.strerror}") from None


# --------------------------------------------------------------------------- signals


class _SignalGuard:
    """Turns the caught signals into :class:`Interrupted` while temporaries may be removed
    (``abortable``), records them while files are being renamed or cleaned up."""

    def __init__(self):
        self.abortable = True
        self.holding = 0
        self.raised = False
        self.pending: list[int] = []
        self.previous: dict[int, object] = {}

    def handle(self, signum, _frame):
        if self.raised or self.holding or not self.abortable:
            self.pending.append(signum)
            return
        self.raised = True
        raise Interrupted(signum, "")

    @contextlib.contextmanager
    def hold(self):
        """No interruption inside (a temporary being created and recorded); a signal that
        arrived meanwhile aborts at the end if aborting is still allowed."""
        self.holding += 1
        try:
            yield
        finally:
            self.holding -= 1
        if not self.holding and self.abortable and self.pending and not self.raised:
            self.raised = True
            raise Interrupted(self.pending[0], "")

    def commit(self):
        """From here on signals wait: the files are being put in place or cleaned up."""
        self.abortable = False

    @property
    def signum(self) -> int:
        return self.pending[0] if self.pending else 0


@contextlib.contextmanager
def _signals_guarded():
    guard = _SignalGuard()
    for signum in _CAUGHT_SIGNALS:
        try:
            current = signal.getsignal(signum)
            # Leave ignored signals (nohup) and handlers someone else installed alone.
            if current in (signal.SIG_DFL, signal.default_int_handler):
                guard.previous[signum] = signal.signal(signum, guard.handle)
        except ValueError:  # not the main thread: signals cannot be handled here
            break
    try:
        yield guard
    finally:
        for signum, previous in guard.previous.items():
            signal.signal(signum, previous)


# --------------------------------------------------------------------------- writing


def write_file(
    target: str, write: Callable[[str], None], *, suffix: str, verify: Callable[[str], None] | None = None
) -> None:
    """Publish one file (see the module docstring). Raises OutputError (nothing written,
    ``target`` untouched), WriteFailed (the write itself failed, ``target`` untouched) or
    Interrupted (``state`` says whether ``target`` was replaced)."""
    published = publish_files([FileWrite(os.fspath(target), write, suffix, verify)], lock=False)
    if published.signum:
        raise Interrupted(published.signum, f"{target} was written")


def publish_files(files: Sequence[FileWrite], *, lock: bool = True) -> Published:
    """Write every file to a verified temporary, then rename them all over their targets
    (under the lock beside the first target when ``lock``), all or none.

    Returns :class:`Published`. On failure raises OutputError / WriteFailed with every
    target as it was, or Interrupted; no temporary is left in either case unless the
    directory refuses to remove it, which the message then names."""
    temporaries: list[str] = []
    with _signals_guarded() as guard:
        try:
            for file in files:
                if os.path.isdir(file.target):
                    raise OutputError(file.target, "it is a directory")
                with guard.hold():
                    tmp = _temporary_beside(file.target, file.suffix)
                    temporaries.append(tmp)
                _write_verified(file, tmp)
            pairs = list(zip(temporaries, (file.target for file in files)))
            with _lock_beside(files[0].target) if lock else contextlib.nullcontext():
                guard.commit()
                backups = _rename_all(pairs)
            _fsync_directories(file.target for file in files)
            return Published([file.target for file in files], guard.signum, backups + _remove(temporaries))
        except Interrupted as interrupted:
            guard.commit()
            left = _remove(temporaries)
            raise Interrupted(interrupted.signum, _untouched(files, left)) from None
        except WriteFailed as error:  # before any rename: say that the targets are as they were
            guard.commit()
            left = _remove(temporaries)
            raise WriteFailed(error.path, f"{error.reason}; {_untouched(files, left)}") from None
        except OutputError as error:
            guard.commit()
            left = _remove(temporaries)
            if left:
                raise type(error)(error.path, f"{error.reason}; could not remove {', '.join(left)}") from None
            raise
        except BaseException:
            guard.commit()
            _remove(temporaries)
            raise


def _untouched(files: Sequence[FileWrite], left: list[str]) -> str:
    names = " and ".join(file.target for file in files)
    state = f"{names} {'are as they were' if len(files) > 1 else 'is as it was'}"
    return state + (f"; could not remove {', '.join(left)}" if left else "")


def _temporary_beside(path: str, suffix: str) -> str:
    directory = os.path.dirname(os.path.abspath(path))
    try:
        # The suffix keeps a name format libraries recognise; the leading dot hides it.
        fd, tmp = tempfile.mkstemp(
            prefix=f".{os.path.basename(path)}.", suffix=f".part{suffix}", dir=directory
        )
    except FileNotFoundError:
        raise OutputError(path, f"directory {directory!r} does not exist") from None
    except OSError as error:
        raise OutputError(path, f"cannot create a file in {directory!r}: {error.strerror}") from None
    os.close(fd)
    return tmp


def _write_verified(file: FileWrite, tmp: str) -> None:
    try:
        file.write(tmp)
        _fsync(tmp)
        if os.stat(tmp).st_size == 0:
            raise WriteFailed(file.target, "nothing reached the disk (the file is empty)")
        if file.verify is not None:
            file.verify(tmp)
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        os.chmod(tmp, 0o666 & ~_current_umask())
    except OutputError:
        raise
    except OSError as error:
        if error.errno in _STORAGE_ERRNOS:
            raise WriteFailed(file.target, error.strerror) from None
        raise OutputError(file.target, error.strerror or str(error)) from None
    except Exception as error:  # a format library's own error: the write failed
        reason = " ".join(str(error).replace(tmp, file.target).split()) or type(error).__name__
        raise WriteFailed(file.target, reason) from None


def _rename_all(pairs: list[tuple[str, str]]) -> list[str]:
    """Rename each temporary over its target; if one fails, put the earlier targets back
    from hard links taken beforehand (an EXR never stays beside the old PNG). Returns the
    hard links it could not remove afterwards."""
    saved = []  # per target: (existed, hard-linked copy of the old file or None)
    try:
        for _tmp, target in pairs:
            existed = os.path.exists(target)
            saved.append((existed, _hard_link_aside(target) if existed and len(pairs) > 1 else None))
        for k, (tmp, target) in enumerate(pairs):
            try:
                os.replace(tmp, target)
            except OSError as error:
                kept = _roll_back(pairs[:k], saved[:k])
                state = "nothing was published" if kept else "some files were already replaced"
                raise OutputError(target, f"cannot replace it: {error.strerror} ({state})") from None
    finally:
        left = _remove([backup for _existed, backup in saved if backup])
    return left


def _hard_link_aside(target: str) -> str | None:
    directory, name = os.path.split(os.path.abspath(target))
    backup = os.path.join(directory, f".{name}.{secrets.token_hex(6)}.bak")
    try:
        os.link(target, backup)
    except OSError:
        return None  # no hard links here: this one cannot be rolled back
    return backup


def _roll_back(done, saved) -> bool:
    kept = True
    for (_tmp, target), (existed, backup) in zip(done, saved):
        try:
            if backup:
                os.replace(backup, target)
            elif not existed:
                os.unlink(target)
            else:
                kept = False
        except OSError:
            kept = False
    return kept


def _remove(paths: Sequence[str]) -> list[str]:
    """Remove what exists of ``paths``; returns those that could not be removed."""
    left = []
    for path in paths:
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        except OSError:
            left.append(path)
    return left


@contextlib.contextmanager
def _lock_beside(target: str):
    """An exclusive flock on ``.<name>.lock`` beside ``target``, removed when released.
    After the lock is granted the file must still be the one at that path (a publisher
    that just finished removes it), else the lock is taken again."""
    path = os.path.join(os.path.dirname(os.path.abspath(target)), f".{os.path.basename(target)}.lock")
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as error:
            raise OutputError(target, f"cannot create the lock file {path!r}: {error.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(path))
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)  # while still locked, so no one locks a file about to vanish
        os.close(fd)


def _fsync(filename: str) -> None:
    fd = os.open(filename, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_directories(targets) -> None:
    # Makes the renames themselves durable; not possible on every platform, never fatal.
    for directory in {os.path.dirname(os.path.abspath(t)) for t in targets}:
        try:
            fd = os.open(directory, os.O_RDONLY)
        except OSError:
            continue
        with contextlib.suppress(OSError):
            os.fsync(fd)
        os.close(fd)


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def verify_npz(path: str) -> None:
    """Raise unless ``path`` is a complete .npz archive (every member's CRC checks)."""
    with zipfile.ZipFile(path) as archive:
        broken = archive.testzip()
    if broken is not None:
        raise OSError(errno.EIO, f"member {broken!r} does not read back")
