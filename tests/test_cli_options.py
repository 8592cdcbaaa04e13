"""The render command's pipeline flags (issue 11): --version, -j/--threads, -v/--verbose,
--res W H, progress without a terminal, frame tokens in -o. Every bad value is one line
and exit code 2 with nothing written."""

from __future__ import annotations

import io
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from usdhair import __version__, cli
from usdhair.pipeline import progress as progress_mod
from usdhair.rendering import output

STAGE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "straight.usda"
FAST = ["--spp", "1", "--resolution", "16x12", "--no-preview"]


def run(argv, capsys):
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def refused(argv, capsys, tmp_path, expected):
    code, _, err = run(argv, capsys)
    lines = [
        line
        for line in err.splitlines()
        if line.strip() and not line.startswith("usage") and not line.startswith(" ")
    ]
    assert code == 2 and "Traceback" not in err, err
    assert len(lines) == 1 and expected in lines[0], err
    assert not [p for p in os.listdir(tmp_path) if p.endswith((".exr", ".png"))]


def test_version():
    proc = subprocess.run([sys.executable, "-m", "usdhair", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"usdhair {__version__}", proc


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--threads", "0"], "--threads"),
        (["--threads", "100000"], "at most"),
        (["-j", "two"], "-j/--threads"),
        (["-v", "3"], "must be 0, 1 or 2"),
        (["-q", "-v", "2"], "disagree"),
        (["--res", "16", "0"], "--res: resolution out of range"),
        (["--res", "16", "x"], "--res: expected two whole numbers"),
        (["--res", "16", "12", "--resolution", "8x8"], "not both"),
        (["-o", "{tmp}/shot.$F4.exr"], "give --frame"),
    ],
    ids=[
        "threads_0",
        "threads_too_many",
        "threads_text",
        "verbose_3",
        "quiet_and_verbose",
        "res_0",
        "res_text",
        "res_and_resolution",
        "token_without_frame",
    ],
)
def test_bad_values_are_one_line_and_nothing_is_written(tmp_path, capsys, argv, expected):
    argv = [a.format(tmp=tmp_path) for a in argv]
    if "-o" not in argv:
        argv += ["-o", str(tmp_path / "x.exr")]
    refused(["render", STAGE, "--spp", "1", *argv], capsys, tmp_path, expected)


@pytest.mark.parametrize(
    "name, frame, expected",
    [
        ("shot.$F4.exr", "12", "shot.0012.exr"),
        ("shot.$F.exr", "12", "shot.12.exr"),
        ("shot.####.exr", "7", "shot.0007.exr"),
        ("shot_$F2_#.exr", "-3", "shot_-3_-3.exr"),
        ("shot.####.exr", "1.5", "shot.0001.5.exr"),  # a fraction is kept: no two frames share a name
    ],
)
def test_frame_tokens_in_the_output_name(tmp_path, capsys, name, frame, expected):
    code, _, err = run(["render", STAGE, "-o", tmp_path / name, "--frame", frame, *FAST, "-q"], capsys)
    assert code == 0, err
    assert sorted(os.listdir(tmp_path)) == [expected]


def test_res_and_threads_render(tmp_path, capsys):
    import numba

    before = numba.get_num_threads()
    try:
        code, _, err = run(
            [
                "render",
                STAGE,
                "-o",
                tmp_path / "x.exr",
                "--spp",
                "1",
                "--res",
                "20",
                "10",
                "-j",
                "1",
                "-q",
                "--no-preview",
            ],
            capsys,
        )
        assert code == 0, err
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)
    assert output.read_exr(tmp_path / "x.exr")["beauty"].shape == (10, 20, 4)


def test_embree_device_config_string():
    from usdhair.embree import binding

    assert binding.device_config(None) is None  # Embree's default: every hardware thread
    assert binding.device_config(1) == b"threads=1"
    assert binding.device_config(12) == b"threads=12"
    for bad in (0, -2, 1.5):
        with pytest.raises(ValueError, match="at least 1"):
            binding.device_config(bad)


# Run in a new process: the render's Embree device is the first, so -j can shape it. The
# spy records what rtcNewDevice is given; the device is then the library's real one.
_SPY = """
import sys
from usdhair import cli
from usdhair.embree import binding
real, seen = binding.library(), []
class Spy:
    def __getattr__(self, name):
        function = getattr(real, name)
        if name != "rtcNewDevice":
            return function
        return lambda config: (seen.append(config), function(config))[1]
binding.library = Spy
code = cli.main(sys.argv[1:])
print("CONFIGS", seen, binding.set_device_threads(1), binding.set_device_threads(None))
sys.exit(code)
"""


def test_threads_reach_embree_and_render_the_same_image(tmp_path):
    """-j 1 creates the Embree device with ``threads=1`` (no -j: Embree's default), and the
    image is the same bit for bit."""
    configs = {}
    for name, extra in (("one", ["-j", "1"]), ("default", [])):
        argv = ["render", str(STAGE), "-o", str(tmp_path / f"{name}.exr"), *FAST, "-q", *extra]
        proc = subprocess.run([sys.executable, "-c", _SPY, *argv], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert "warning" not in proc.stderr, proc.stderr
        configs[name] = proc.stdout.split("CONFIGS", 1)[1].split()
    assert configs["one"] == ["[b'threads=1']", "True", "False"]  # a later other count is refused
    assert configs["default"] == ["[None]", "False", "True"]
    one, default = output.read_exr(tmp_path / "one.exr"), output.read_exr(tmp_path / "default.exr")
    assert list(one) == list(default) and all(np.array_equal(one[k], default[k]) for k in one)


def test_without_a_terminal_progress_is_plain_lines_and_verbose_2_shows_the_settings(tmp_path, capsys):
    code, out, err = run(
        [
            "render",
            STAGE,
            "-o",
            tmp_path / "x.exr",
            "--spp",
            "2",
            "--resolution",
            "16x12",
            "--no-preview",
            "-v",
            "2",
        ],
        capsys,
    )
    assert code == 0, err
    lines = err.splitlines()
    assert lines[0].startswith(f"usdhair: rendering {STAGE} to {tmp_path / 'x.exr'}: 16x12, 2 spp"), err
    assert lines[1].startswith("usdhair: 0/2 samples, "), err  # before the first pass
    assert "\r" not in err and "usdhair: wrote" in out


def test_a_range_shows_the_settings_once_and_progress_for_every_frame(tmp_path, capsys):
    code, _, err = run(
        [
            "render",
            STAGE,
            "-o",
            tmp_path / "r.$F4.exr",
            "-f",
            "1-2",
            "--spp",
            "1",
            "--res",
            "16",
            "12",
            "--no-preview",
            "-v",
            "2",
        ],
        capsys,
    )
    assert code == 0, err
    assert err.count("usdhair: rendering ") == 1 and "and 1 more frame(s): 16x12" in err, err
    assert err.count("usdhair: 0/1 samples") == 2, err
    assert sorted(os.listdir(tmp_path)) == ["r.0001.exr", "r.0002.exr"]
    code, out, err = run(
        [
            "render",
            STAGE,
            "-o",
            tmp_path / "r.$F4.exr",
            "-f",
            "1-2",
            "--spp",
            "1",
            "--res",
            "16",
            "12",
            "--no-preview",
            "-q",
        ],
        capsys,
    )
    assert code == 0 and err == "" and out == "", (out, err)


def test_progress_lines_are_periodic_with_an_eta():
    stream = io.StringIO()
    progress = progress_mod.ProgressLines(stream, period=0.0)
    for done in range(5):
        progress(done, 4)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 5
    assert lines[0].startswith("usdhair: 0/4 samples") and "ETA" not in lines[0]
    assert "ETA" in lines[2] and "ETA" not in lines[4]
    quiet = io.StringIO()
    slow = progress_mod.ProgressLines(quiet, period=3600.0)
    for done in range(5):
        slow(done, 4)
    assert len(quiet.getvalue().splitlines()) == 1  # only the first, within the period
