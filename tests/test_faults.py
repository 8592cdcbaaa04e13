"""Outputs survive every failure (issue 13): a full disk, a file-size limit, a folder that
will not let files be removed, signals while publishing, two renders publishing at once,
and a checkpoint aimed at one of the render's own files. Each case checks the exit code,
the one line the user sees, that the previous outputs are byte for byte what they were,
and that no temporary is left.

Without root: the full disk is a fake writer (ENOSPC at fsync, as delayed allocation
reports it), the size limit a real ``RLIMIT_FSIZE`` in a subprocess, signals real signals
sent to a subprocess whose writer is slowed down at the moment under test.
"""

from __future__ import annotations

import errno
import os
import pathlib
import resource
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from usdhair import cli
from usdhair.rendering import output, publish

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
STAGE = EXAMPLES / "straight.usda"
FAST = ["--spp", "1", "--resolution", "16x12", "-q"]
GOOD_EXR = b"a good image from an earlier render"
GOOD_PNG = b"its preview"


@pytest.fixture
def shot(tmp_path):
    """A folder holding a good out.exr/out.png pair from an earlier render."""
    (tmp_path / "out.exr").write_bytes(GOOD_EXR)
    (tmp_path / "out.png").write_bytes(GOOD_PNG)
    return tmp_path


def assert_pair_untouched(folder, extra=()):
    assert (folder / "out.exr").read_bytes() == GOOD_EXR
    assert (folder / "out.png").read_bytes() == GOOD_PNG
    assert sorted(os.listdir(folder)) == sorted(["out.exr", "out.png", *extra])


def run(argv, capsys):
    code = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.err


def one_error_line(err):
    assert "Traceback" not in err and "Warning:" not in err, err
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("usdhair: warning")]
    assert len(lines) == 1, err
    return lines[0]


# --------------------------------------------------------------------------- full disk, size limit


def test_a_full_disk_is_an_error_and_keeps_the_previous_pair(shot, capsys, monkeypatch):
    real_fsync = os.fsync

    def full(fd):  # ext4 with delayed allocation reports ENOSPC when the data is flushed
        real_fsync(fd)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(publish.os, "fsync", full)
    code, err = run(["render", STAGE, "-o", shot / "out.exr", *FAST], capsys)
    line = one_error_line(err)
    assert code == 1, err
    assert f"{shot / 'out.exr'}: cannot write: No space left on device" in line, line
    assert f"{shot / 'out.exr'} and {shot / 'out.png'} are as they were" in line, line
    assert_pair_untouched(shot)


def test_a_writer_that_reports_success_on_a_short_file_is_caught(shot, capsys, monkeypatch):
    real_write = output._oiio_write

    def truncating(filename, spec, pixels):  # what a size limit did: OK returned, half a file
        real_write(filename, spec, pixels)
        with open(filename, "r+b") as f:
            f.truncate(os.path.getsize(filename) // 2)

    monkeypatch.setattr(output, "_oiio_write", truncating)
    code, err = run(["render", STAGE, "-o", shot / "out.exr", *FAST], capsys)
    line = one_error_line(err)
    assert code == 1 and f"{shot / 'out.exr'}: cannot write:" in line, err
    assert_pair_untouched(shot)


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))


def test_a_file_size_limit_is_an_error_and_keeps_the_previous_pair(shot, tmp_path_factory, capsys):
    # The same render once without the limit, so that the limited process only loads
    # compiled kernels: numba saving one to its cache would hit the limit first.
    warm = tmp_path_factory.mktemp("warm")
    assert (
        cli.main(
            ["render", str(STAGE), "-o", str(warm / "w.exr"), "--spp", "1", "--resolution", "64x48", "-q"]
        )
        == 0
    ), capsys.readouterr().err
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "usdhair",
            "render",
            str(STAGE),
            "-o",
            str(shot / "out.exr"),
            "--spp",
            "1",
            "--resolution",
            "64x48",
            "-q",
        ],
        capture_output=True,
        text=True,
        preexec_fn=_limit_file_size,
        timeout=300,
    )
    line = one_error_line(proc.stderr)
    assert proc.returncode == 1, proc.stderr
    assert f"{shot / 'out.exr'}: cannot write" in line, line
    assert_pair_untouched(shot)


def test_a_full_disk_loses_the_checkpoint_not_the_render(tmp_path, capsys, monkeypatch):
    def full(file, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez", full)
    checkpoint = tmp_path / "ck.npz"
    code, err = run(
        [
            "render",
            STAGE,
            "-o",
            tmp_path / "out.exr",
            *FAST,
            "--integrator",
            "path",
            "--checkpoint",
            checkpoint,
            "--checkpoint-every",
            "1",
        ],
        capsys,
    )
    assert code == 0, err
    assert "Traceback" not in err
    warnings = [line for line in err.splitlines() if "ck.npz" in line]
    assert len(warnings) == 1 and "No space left on device" in warnings[0], err
    assert output.read_exr(tmp_path / "out.exr")["beauty"].shape == (12, 16, 4)
    assert sorted(os.listdir(tmp_path)) == ["out.exr", "out.png"]


# --------------------------------------------------------------------------- a checkpoint over an input


def _dome_stage(tmp_path):
    texture = tmp_path / "env.exr"
    output.write_exr(texture, {"beauty": np.full((4, 8, 4), 0.5, np.float32)})
    text = STAGE.read_text().replace(
        'def Xform "World"',
        f'''def DomeLight "Dome"
{{
    asset inputs:texture:file = @{texture}@
}}

def Xform "World"''',
        1,
    )
    stage = tmp_path / "dome.usda"
    stage.write_text(text)
    return stage, texture


@pytest.mark.parametrize("target", ["stage", "texture", "output", "preview"])
def test_a_checkpoint_over_one_of_the_renders_own_files_is_refused_before_rendering(tmp_path, capsys, target):
    stage, texture = _dome_stage(tmp_path)
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD_EXR)
    (tmp_path / "out.png").write_bytes(GOOD_PNG)
    checkpoint = {"stage": stage, "texture": texture, "output": out, "preview": tmp_path / "out.png"}[target]
    before = {name: (tmp_path / name).read_bytes() for name in os.listdir(tmp_path)}
    start = time.perf_counter()
    code, err = run(
        [
            "render",
            stage,
            "-o",
            out,
            "--spp",
            "100000",
            "-q",
            "--integrator",
            "path",
            "--checkpoint",
            checkpoint,
        ],
        capsys,
    )  # the render would take hours
    line = one_error_line(err)
    assert code == 2 and f"{checkpoint}: cannot write: the checkpoint would overwrite" in line, line
    assert time.perf_counter() - start < 60
    assert {name: (tmp_path / name).read_bytes() for name in os.listdir(tmp_path)} == before


def test_an_output_over_an_input_texture_is_refused(tmp_path, capsys):
    stage, texture = _dome_stage(tmp_path)
    before = texture.read_bytes()
    code, err = run(["render", stage, "-o", texture, *FAST], capsys)
    line = one_error_line(err)
    assert code == 2 and f"{texture}: cannot write: the output would overwrite" in line, line
    assert texture.read_bytes() == before


def test_a_later_frame_over_an_input_texture_is_refused_before_the_first_renders(tmp_path, capsys):
    # A range's outputs are all checked before rendering: frame 2's name is the texture.
    stage, _ = _dome_stage(tmp_path)
    texture = tmp_path / "env.0002.exr"
    os.replace(tmp_path / "env.exr", texture)
    stage.write_text(stage.read_text().replace("env.exr", "env.0002.exr"))
    before = texture.read_bytes()
    code, err = run(["render", stage, "-o", tmp_path / "env.$F4.exr", "-f", "1-3", *FAST], capsys)
    line = one_error_line(err)
    assert code == 2 and f"{texture}: cannot write: the output would overwrite" in line, line
    assert texture.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["dome.usda", "env.0002.exr"]  # frame 1 not rendered


# --------------------------------------------------------------------------- a folder that keeps files


def test_a_folder_that_does_not_let_files_be_removed_is_refused_before_rendering(shot, capsys, monkeypatch):
    real_unlink = os.unlink

    def refuse_in_shot(path, *args, **kwargs):
        if os.path.dirname(os.path.abspath(path)) == str(shot):
            raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))
        return real_unlink(path, *args, **kwargs)

    monkeypatch.setattr(os, "unlink", refuse_in_shot)
    monkeypatch.setattr(os, "remove", refuse_in_shot)
    code, err = run(["render", STAGE, "-o", shot / "out.exr", *FAST], capsys)
    line = one_error_line(err)
    assert code == 2 and "does not let them be removed" in line, line
    probes = [name for name in os.listdir(shot) if name.startswith(".usdhair-probe-")]
    assert len(probes) == 1 and probes[0] in line, line  # the only file left, and it is named
    assert (shot / probes[0]).stat().st_size == 0
    monkeypatch.undo()
    (shot / probes[0]).unlink()
    assert_pair_untouched(shot)


def test_cleanup_that_fails_after_the_checks_names_what_is_left(shot, monkeypatch):
    """Removal refused only once writing has started: the failure is still one error, and
    it names the file it could not remove."""
    real_unlink = os.unlink

    def refuse_parts(path, *args, **kwargs):
        if ".part" in os.path.basename(path):
            raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))
        return real_unlink(path, *args, **kwargs)

    def broken(tmp):
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "unlink", refuse_parts)
    with pytest.raises(publish.WriteFailed) as info:
        publish.write_file(str(shot / "out.exr"), broken, suffix=".exr")
    left = [name for name in os.listdir(shot) if ".part" in name]
    assert len(left) == 1 and left[0] in str(info.value) and "could not remove" in str(info.value)


# --------------------------------------------------------------------------- signals

DRIVER = textwrap.dedent("""
    import os, sys, time
    import numpy as np
    from usdhair import cli
    from usdhair.rendering import output

    moment = sys.argv[1]

    def pause():
        print("NOW", flush=True)
        time.sleep(30)

    if moment == "writing":
        real_write = output._oiio_write
        def write(filename, spec, pixels):
            real_write(filename, spec, pixels)   # a complete temporary, not yet renamed
            pause()
        output._oiio_write = write
    elif moment == "renaming":
        real_replace = os.replace
        def replace(src, dst):
            real_replace(src, dst)
            if dst.endswith(".exr"):             # between the EXR's and the PNG's rename
                pause()
        os.replace = replace
    elif moment == "checkpoint":
        real_savez = np.savez
        def savez(file, *args, **kwargs):
            real_savez(file, *args, **kwargs)
            pause()
        np.savez = savez
    sys.exit(cli.main(sys.argv[2:]))
""")


def _interrupt_at(moment, signum, argv):
    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER, moment, *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "NOW", proc.communicate()
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    return proc.returncode, err


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_while_writing_removes_the_temporaries_and_keeps_the_pair(shot, signum):
    code, err = _interrupt_at("writing", signum, ["render", STAGE, "-o", shot / "out.exr", *FAST])
    line = one_error_line(err)
    assert code == 128 + signum, err
    assert "interrupted; no image was written" in line and "are as they were" in line, line
    assert_pair_untouched(shot)


def test_a_signal_while_renaming_finishes_the_pair_and_says_so(shot):
    code, err = _interrupt_at("renaming", signal.SIGTERM, ["render", STAGE, "-o", shot / "out.exr", *FAST])
    line = one_error_line(err)
    assert code == 128 + signal.SIGTERM, err
    assert "the render had finished" in line and str(shot / "out.png") in line, line
    assert (shot / "out.exr").read_bytes() != GOOD_EXR and (shot / "out.png").read_bytes() != GOOD_PNG
    assert output.read_exr(shot / "out.exr")["beauty"].shape == (12, 16, 4)
    assert sorted(os.listdir(shot)) == ["out.exr", "out.png"]


def test_a_signal_during_a_checkpoint_save_leaves_the_old_checkpoint_and_no_temporary(tmp_path):
    checkpoint = tmp_path / "ck.npz"
    checkpoint.write_bytes(b"an older checkpoint")
    code, err = _interrupt_at(
        "checkpoint",
        signal.SIGTERM,
        [
            "render",
            STAGE,
            "-o",
            tmp_path / "out.exr",
            *FAST,
            "--integrator",
            "path",
            "--checkpoint",
            checkpoint,
        ],
    )
    line = one_error_line(err)
    assert code == 128 + signal.SIGTERM, err
    assert f"no image was written; {checkpoint} is as it was" in line, line
    assert checkpoint.read_bytes() == b"an older checkpoint"
    assert sorted(os.listdir(tmp_path)) == ["ck.npz"]


# --------------------------------------------------------------------------- two renders at once

PUBLISHER = textwrap.dedent("""
    import os, sys, time
    from usdhair.rendering import publish

    folder, tag, go = sys.argv[1], sys.argv[2], sys.argv[3]
    real_replace = os.replace
    def replace(src, dst):
        real_replace(src, dst)
        if dst.endswith(".exr") and go != "-":
            print("RENAMED", flush=True)
            while not os.path.exists(go):   # a slow file system between the two renames
                time.sleep(0.01)
    os.replace = replace

    def writer(text):
        def write(tmp):
            with open(tmp, "w") as f:
                f.write(text)
        return write

    files = [publish.FileWrite(os.path.join(folder, "out." + ext), writer(tag + " " + ext), "." + ext)
             for ext in ("exr", "png")]
    print("PUBLISHING", flush=True)
    publish.publish_files(files)
""")


def test_two_renders_publishing_the_same_pair_never_mix_it(tmp_path):
    """The first publisher stops between its two renames until the second one has started
    publishing; without the lock the second's EXR would end up beside the first's PNG."""
    folder, go = tmp_path / "out", tmp_path / "go"
    folder.mkdir()
    first = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, str(folder), "A", str(go)], stdout=subprocess.PIPE, text=True
    )
    second = None
    try:
        assert first.stdout.readline().strip() == "PUBLISHING"
        assert first.stdout.readline().strip() == "RENAMED"
        second = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, str(folder), "B", "-"], stdout=subprocess.PIPE, text=True
        )
        assert second.stdout.readline().strip() == "PUBLISHING"
        time.sleep(1.0)  # the second reaches the lock (or, without one, renames)
        go.touch()
        assert first.wait(timeout=60) == 0 and second.wait(timeout=60) == 0
    finally:
        for proc in (first, second):
            if proc is not None:
                proc.kill()
    assert (folder / "out.exr").read_text() == "B exr"
    assert (folder / "out.png").read_text() == "B png"
    assert sorted(os.listdir(folder)) == ["out.exr", "out.png"]  # the lock file goes too


def test_a_ctrl_c_that_usd_swallows_still_stops_the_render(shot, capsys, monkeypatch):
    """USD catches a KeyboardInterrupt raised while it imports a Python module during
    stage opening (it printed a warning and the render ran on, for hours at high spp)."""
    from usdhair.usd import scene

    real_open = scene.open_stage

    def open_and_swallow(path):
        stage = real_open(path)
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
        except KeyboardInterrupt:
            pass  # what TfScriptModuleLoader did with it
        return stage

    monkeypatch.setattr(scene, "open_stage", open_and_swallow)
    code, err = run(
        ["render", STAGE, "-o", shot / "out.exr", "--spp", "500", "--resolution", "16x12", "-q"], capsys
    )
    assert code == 130 and "interrupted; no image was written" in err, err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # given back
    assert_pair_untouched(shot)


def test_a_ctrl_c_inside_a_callback_is_not_printed_as_a_traceback(monkeypatch):
    """numba's compiler calls back into Python through ctypes, where a KeyboardInterrupt
    cannot propagate and Python prints it as an ignored exception with a traceback (seen
    with a cold kernel cache); the guard drops that print and raises at the next check."""
    import ctypes

    from usdhair.pipeline.interrupts import CtrlC

    printed = []  # what Python's hook would have printed
    monkeypatch.setattr(sys, "unraisablehook", printed.append)
    guard = CtrlC()
    guard.arm()
    try:
        callback = ctypes.CFUNCTYPE(None)(lambda: os.kill(os.getpid(), signal.SIGINT) or time.sleep(0.5))
        callback()
        with pytest.raises(KeyboardInterrupt):
            guard.check()
    finally:
        guard.release()
    assert printed == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert sys.unraisablehook == printed.append
