"""EXR and preview writing: layout, metadata, atomicity and color management."""

import os

import numpy as np
import OpenImageIO as oiio
import pytest

from usdhair.rendering import output
from usdhair.rendering.output import OutputError, read_exr, read_exr_metadata, write_exr, write_preview

H, W = 6, 9


def srgb_encode(linear):
    """IEC 61966-2-1 sRGB encoding, written out here independently of OCIO."""
    linear = np.asarray(linear, dtype=np.float64)
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)


def make_aovs(seed=0):
    rng = np.random.default_rng(seed)
    return {
        "beauty": rng.random((H, W, 4), dtype=np.float32),
        "depth": rng.random((H, W, 1), dtype=np.float32) * 100.0,
        "specular": rng.random((H, W, 3), dtype=np.float32),
        "volumeDiffuse": rng.random((H, W, 3), dtype=np.float32),
        "glints": rng.random((H, W, 3), dtype=np.float32),
    }


def file_spec(path):
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    fmt = inp.format_name()
    inp.close()
    return spec, fmt


def test_exr_round_trip_layers_and_metadata(tmp_path):
    path = tmp_path / "frame.exr"
    aovs = make_aovs()
    metadata = {"usdhair:spp": 64, "usdhair:renderSeconds": 12.5, "usdhair:camera": "/World/Camera"}
    write_exr(path, aovs, metadata)

    back = read_exr(path)
    assert set(back) == set(aovs)
    for name, data in aovs.items():
        assert back[name].dtype == np.float32
        np.testing.assert_array_equal(back[name], data)  # float32 is lossless

    header = read_exr_metadata(path)
    assert header["usdhair:spp"] == 64
    assert header["usdhair:renderSeconds"] == pytest.approx(12.5)
    assert header["usdhair:camera"] == "/World/Camera"


def test_exr_channel_names_and_layout(tmp_path):
    path = tmp_path / "frame.exr"
    write_exr(path, make_aovs(), {})
    spec, fmt = file_spec(path)
    assert fmt == "openexr"
    assert spec.tile_width == 0  # scanline, not tiled
    assert spec.format == oiio.FLOAT
    names = list(spec.channelnames)
    assert names[:5] == ["R", "G", "B", "A", "Z"]
    # OpenEXR stores the remaining channels sorted by name, so layers come out sorted.
    assert names[5:] == [
        "glints.R",
        "glints.G",
        "glints.B",
        "specular.R",
        "specular.G",
        "specular.B",
        "volumeDiffuse.R",
        "volumeDiffuse.G",
        "volumeDiffuse.B",
    ]
    assert output.exr_channel_names(make_aovs())[:5] == names[:5]
    assert spec.channelnames[spec.alpha_channel] == "A"
    assert spec.channelnames[spec.z_channel] == "Z"
    assert (spec.width, spec.height) == (W, H)


def test_exr_half_precision(tmp_path):
    path = tmp_path / "half.exr"
    aovs = make_aovs(1)
    write_exr(path, aovs, {}, half=True)
    spec, _ = file_spec(path)
    assert spec.format == oiio.HALF
    back = read_exr(path)
    for name, data in aovs.items():
        # half has an 11-bit significand: relative error below 2^-11.
        np.testing.assert_allclose(back[name], data, rtol=2.0**-11, atol=1e-7)


def only_file_left(directory, name):
    return sorted(os.listdir(directory)) == [name]


def test_failing_write_keeps_existing_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "frame.exr"
    good = make_aovs(2)
    write_exr(path, good, {"usdhair:spp": 4})
    before = path.read_bytes()

    def broken_write(filename, spec, pixels):
        with open(filename, "wb") as f:  # a half-written temporary, then a crash
            f.write(b"\x76\x2f\x31\x01 partial")
        raise RuntimeError("disk full (simulated)")

    monkeypatch.setattr(output, "_oiio_write", broken_write)
    with pytest.raises(OutputError) as info:
        write_exr(path, make_aovs(3), {})
    assert "disk full" in info.value.reason
    assert info.value.path == str(path)
    assert path.read_bytes() == before
    assert only_file_left(tmp_path, "frame.exr")
    monkeypatch.undo()
    np.testing.assert_array_equal(read_exr(path)["beauty"], good["beauty"])


@pytest.mark.parametrize(
    "bad",
    [
        {"beauty": np.zeros((H, W, 3), np.float32)},  # beauty needs RGBA
        {"beauty": np.zeros((H, W, 4), np.float32), "depth": np.zeros((H, W, 3))},
        {"beauty": np.zeros((H, W, 4), np.float32), "specular": np.zeros((H + 1, W, 3))},
        {"specular": np.zeros((H, W), np.float32)},
        {},
    ],
)
def test_bad_layers_raise_and_keep_existing_file(tmp_path, bad):
    path = tmp_path / "frame.exr"
    write_exr(path, make_aovs(), {})
    before = path.read_bytes()
    with pytest.raises(OutputError):
        write_exr(path, bad, {})
    assert path.read_bytes() == before
    assert only_file_left(tmp_path, "frame.exr")


def test_bad_metadata_type_raises(tmp_path):
    with pytest.raises(OutputError, match="metadata"):
        write_exr(tmp_path / "x.exr", make_aovs(), {"usdhair:bad": [1, 2]})
    assert os.listdir(tmp_path) == []


def test_missing_directory_raises_clear_error(tmp_path):
    path = tmp_path / "no" / "such" / "dir" / "frame.exr"
    with pytest.raises(OutputError, match="does not exist"):
        write_exr(path, make_aovs(), {})
    with pytest.raises(OutputError):
        write_preview(tmp_path / "no" / "p.png", np.zeros((2, 2, 3), np.float32))


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores directory permissions")
def test_unwritable_directory_raises(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(OutputError):
            write_exr(locked / "frame.exr", make_aovs(), {})
    finally:
        locked.chmod(0o700)


def read_png(path):
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None and inp.format_name() == "png"
    pixels = inp.read_image(oiio.UINT8)
    inp.close()
    return pixels


def test_preview_default_view_maps_mid_grey(tmp_path, monkeypatch):
    monkeypatch.delenv("OCIO", raising=False)
    path = tmp_path / "preview.png"
    grey = np.full((H, W, 3), 0.18, np.float32)
    write_preview(path, grey)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pixels = read_png(path)
    assert pixels.shape == (H, W, 3)
    # Built-in config default view: ACES 2.0 SDR 100 nits, which places scene mid grey
    # (0.18) at 10 nits, i.e. display-linear 0.1, then sRGB-encodes it.
    expected = round(float(srgb_encode(0.1)) * 255)
    assert expected == 89
    assert np.all(np.abs(pixels.astype(int) - expected) <= 1)
    assert only_file_left(tmp_path, "preview.png")


def test_preview_untonemapped_view_is_plain_srgb_with_straight_alpha(tmp_path, monkeypatch):
    monkeypatch.delenv("OCIO", raising=False)
    path = tmp_path / "preview.png"
    alpha = np.full((H, W), 0.5, np.float32)
    premultiplied = np.full((H, W, 3), 0.18 * 0.5, np.float32)
    write_preview(path, premultiplied, alpha=alpha, view="Un-tone-mapped")
    pixels = read_png(path)
    assert pixels.shape == (H, W, 4)
    # Gray has equal components in every RGB primaries, so the ACEScg -> Rec.709
    # matrix leaves it at 0.18; only the sRGB encoding remains.
    assert np.all(np.abs(pixels[..., :3].astype(int) - round(float(srgb_encode(0.18)) * 255)) <= 1)
    assert np.all(pixels[..., 3] == 128)


TINY_CONFIG = """ocio_profile_version: 2
roles:
  default: linear
  scene_linear: linear
file_rules:
  - !<Rule> {name: Default, colorspace: default}
displays:
  testDisplay:
    - !<View> {name: squareRoot, colorspace: gamma2}
colorspaces:
  - !<ColorSpace>
    name: linear
  - !<ColorSpace>
    name: gamma2
    to_scene_reference: !<ExponentTransform> {value: [2, 2, 2, 1]}
"""


def test_preview_uses_ocio_environment_config(tmp_path, monkeypatch):
    config_path = tmp_path / "tiny.ocio"
    config_path.write_text(TINY_CONFIG)
    monkeypatch.setenv("OCIO", str(config_path))
    path = tmp_path / "preview.png"
    ramp = np.linspace(0.0, 1.0, W, dtype=np.float32)
    rgb = np.broadcast_to(ramp[None, :, None], (H, W, 3))
    write_preview(path, rgb)
    pixels = read_png(path)
    expected = np.floor(np.sqrt(ramp) * 255 + 0.5)
    np.testing.assert_allclose(pixels[0, :, 0], expected, atol=1)


def test_preview_rejects_bad_shape_without_touching_target(tmp_path):
    path = tmp_path / "preview.png"
    write_preview(path, np.zeros((2, 2, 3), np.float32))
    before = path.read_bytes()
    with pytest.raises(OutputError):
        write_preview(path, np.zeros((2, 2, 4), np.float32))
    with pytest.raises(OutputError):
        write_preview(path, np.zeros((2, 2, 3), np.float32), view="no such view")
    assert path.read_bytes() == before
    assert only_file_left(tmp_path, "preview.png")
