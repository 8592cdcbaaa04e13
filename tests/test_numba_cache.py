"""The numba cache directory follows every numba-using source of usdhair (numba_cache.py):
an edit to a module whose kernels others inline cannot leave stale compiled code behind."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import time

import usdhair  # noqa: F401  (configures the cache before numba compiles anything)
from usdhair import hashing, numba_cache
from usdhair.shading import dual_tables


def _copy_package(tmp_path):
    root = tmp_path / "usdhair"
    shutil.copytree(numba_cache.PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def test_key_changes_with_any_numba_module_and_only_with_those(tmp_path):
    root = _copy_package(tmp_path)
    before = numba_cache.sources_key(root)
    assert numba_cache.sources_key(root) == before
    errors = root / "errors.py"
    assert b"numba" not in errors.read_bytes()
    errors.write_text(errors.read_text() + "\n# an edit that compiles nothing\n")
    assert numba_cache.sources_key(root) == before
    # A function-local import (the CLI sizing numba's thread pool) defines no kernel either.
    errors.write_text(errors.read_text() + "\ndef threads():\n    import numba\n\n    return numba\n")
    assert numba_cache.sources_key(root) == before
    # artist.py's lobes are inlined by dual_tables' kernels: editing it alone must move the key.
    artist = root / "shading" / "artist.py"
    artist.write_text(artist.read_text() + "\n# changed lobes\n")
    assert numba_cache.sources_key(root) != before
    # layout.py imports no numba, but its column constants are frozen into every kernel.
    again = numba_cache.sources_key(root)
    layout = root / "shading" / "layout.py"
    layout.write_text(layout.read_text() + "\n# moved a column\n")
    assert numba_cache.sources_key(root) != again


def test_kernels_are_cached_under_the_keyed_directory():
    directory = str(numba_cache.cache_dir())
    from numba.core import config

    assert config.CACHE_DIR == directory == os.environ["NUMBA_CACHE_DIR"]
    for kernel in (hashing.mix64, dual_tables.build_set_kernel):
        assert kernel._cache._cache_path.startswith(directory + os.sep), kernel


def test_subprocesses_use_the_same_directory_not_a_nested_one():
    code = "import usdhair; from numba.core import config; print(config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(numba_cache.cache_dir())


def test_a_read_only_base_falls_back_to_the_users_cache_still_keyed(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("a file where the cache directory would go")
    env = dict(os.environ, USDHAIR_NUMBA_CACHE=str(blocker / "cache"), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    env.pop("NUMBA_CACHE_DIR", None)
    code = "import usdhair; from numba.core import config; print(config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    expected = tmp_path / "xdg" / "usdhair" / "numba" / numba_cache.sources_key()
    assert out.stdout.strip() == str(expected)


def _import_with_cache_base(base):
    env = dict(os.environ, USDHAIR_NUMBA_CACHE=str(base))
    env.pop("NUMBA_CACHE_DIR", None)
    code = "import usdhair; from numba.core import config; print(config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    return pathlib.Path(out.stdout.strip())


def _make_old(directory, stamped):
    directory.mkdir()
    (directory / "data.txt").write_text("keep me")
    if stamped:
        (directory / numba_cache.STAMP).write_text("")
    hours_ago = time.time() - 3 * numba_cache.STALE_AFTER_SECONDS
    os.utime(directory, (hours_ago, hours_ago))


def test_only_stale_directories_the_package_created_are_removed(tmp_path):
    """A user's directory named with 16 hex digits is never removed by ``import usdhair``
    (it used to be, under NUMBA_CACHE_DIR); an old stamped cache of other sources is."""
    users = tmp_path / "0123456789abcdef"
    ours = tmp_path / "fedcba9876543210"
    _make_old(users, stamped=False)
    _make_old(ours, stamped=True)
    created = _import_with_cache_base(tmp_path)
    assert created == tmp_path / numba_cache.sources_key()
    assert (created / numba_cache.STAMP).is_file()  # the new one is marked as ours
    assert (users / "data.txt").read_text() == "keep me"
    assert not ours.exists()


def test_a_symlinked_lookalike_is_not_followed(tmp_path):
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / numba_cache.STAMP).write_text("")
    (target / "data.txt").write_text("keep me")
    base = tmp_path / "base"
    base.mkdir()
    link = base / "0123456789abcdef"
    link.symlink_to(target, target_is_directory=True)
    hours_ago = time.time() - 3 * numba_cache.STALE_AFTER_SECONDS
    os.utime(link, (hours_ago, hours_ago), follow_symlinks=False)
    _import_with_cache_base(base)
    assert link.is_symlink() and (target / "data.txt").read_text() == "keep me"


class _Terminal:
    def __init__(self, tty):
        self.tty, self.text = tty, ""

    def isatty(self):
        return self.tty

    def write(self, text):
        self.text += text

    def flush(self):
        pass


def test_the_first_run_notice_is_one_line_on_a_terminal_only_while_kernels_are_missing(tmp_path, monkeypatch):
    empty = tmp_path / "cache"
    empty.mkdir()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(empty))
    terminal, pipe = _Terminal(True), _Terminal(False)
    assert numba_cache.first_run_notice(terminal) and terminal.text.count("\n") == 1
    assert "compiling" in terminal.text and str(empty) in terminal.text
    assert not numba_cache.first_run_notice(pipe) and pipe.text == ""  # logs and pipes unchanged
    # Once the renderer's kernels are in the cache, nothing is said.
    (empty / "embree_0").mkdir()
    (empty / "embree_0" / "trace._primary_kernel-263.py311.nbi").write_bytes(b"")
    again = _Terminal(True)
    assert not numba_cache.first_run_notice(again) and again.text == ""


def test_this_checkouts_kernels_count_as_cached_after_a_render():
    import numpy as np

    from usdhair.embree import binding, trace

    scene = binding.EmbreeScene()
    scene.commit()
    trace.trace_primary(scene, np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
    scene.close()
    assert numba_cache.kernels_cached()
