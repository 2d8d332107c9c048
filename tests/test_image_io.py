import os
import struct
import zlib

import numpy as np
import pytest

from fclouds import image_io
from fclouds.image_io import (linear_to_srgb, read_exr, read_png, write_exr, write_image,
                              write_png)


def srgb_ref(x):
    """IEC 61966-2-1 formula, scalar."""
    return 12.92 * x if x <= 0.0031308 else 1.055 * x ** (1 / 2.4) - 0.055


def sample_image(h=5, w=7):
    rng = np.random.default_rng(0)
    rgba = rng.random((h, w, 4)).astype(np.float32)
    rgba[..., :3] *= rgba[..., 3:]                    # premultiplied
    depth = rng.uniform(1, 100, (h, w)).astype(np.float32)
    rgba[0] = [0.25, 0.5, 0.75, 1.0]                  # a distinct top row
    depth[0] = 1e10
    return rgba, depth


def leftovers(directory):
    return [n for n in os.listdir(directory) if ".tmp" in n]


# ------------------------------------------------------------------ EXR


def test_exr_round_trip_exact(tmp_path):
    rgba, depth = sample_image()
    rgba[1, 2] = [1e-30, 3.5e20, -0.0, 12345.678]    # any float32 survives
    path = tmp_path / "out.exr"
    write_exr(path, rgba, depth)
    ch = read_exr(path)
    assert set(ch) == {"R", "G", "B", "A", "Z"}
    for i, name in enumerate("RGBA"):
        assert ch[name].dtype == np.float32 and ch[name].shape == (5, 7)
        np.testing.assert_array_equal(ch[name], rgba[..., i])
    np.testing.assert_array_equal(ch["Z"], depth)
    # row order: row 0 of the file is the top row we wrote
    np.testing.assert_array_equal(ch["R"][0], np.full(7, 0.25, np.float32))
    assert ch["Z"][0, 0] == np.float32(1e10)
    assert leftovers(tmp_path) == []


def test_exr_header_single_part_zip(tmp_path):
    import OpenEXR

    if not hasattr(OpenEXR, "File"):
        pytest.skip("legacy OpenEXR API")
    rgba, depth = sample_image()
    path = tmp_path / "h.exr"
    write_exr(path, rgba, depth)
    f = OpenEXR.File(str(path), separate_channels=True)
    assert len(f.parts) == 1
    assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION


def test_exr_accepts_float64_and_rejects_bad_input(tmp_path):
    rgba, depth = sample_image()
    write_exr(tmp_path / "a.exr", rgba.astype(np.float64), depth.astype(np.float64))
    np.testing.assert_array_equal(read_exr(tmp_path / "a.exr")["G"], rgba[..., 1])
    bad = rgba.copy()
    bad[2, 2, 0] = np.nan
    with pytest.raises(ValueError):
        write_exr(tmp_path / "b.exr", bad, depth)
    bad_d = depth.copy()
    bad_d[0, 0] = np.inf
    with pytest.raises(ValueError):
        write_exr(tmp_path / "b.exr", rgba, bad_d)
    with pytest.raises(ValueError):
        write_exr(tmp_path / "b.exr", rgba, depth[:-1])
    with pytest.raises(ValueError):
        write_exr(tmp_path / "b.exr", rgba[..., :3], depth)
    assert not (tmp_path / "b.exr").exists()
    assert leftovers(tmp_path) == []


# ------------------------------------------------------------------ sRGB / PNG


def test_linear_to_srgb_formula():
    xs = np.array([0.0, 0.001, 0.0031308, 0.004, 0.18, 0.5, 1.0])
    np.testing.assert_allclose(linear_to_srgb(xs), [srgb_ref(x) for x in xs], rtol=1e-12)
    assert linear_to_srgb(0.5) == pytest.approx(0.735356983, abs=1e-8)
    # not a pure gamma 2.2
    assert abs(linear_to_srgb(0.5) - 0.5 ** (1 / 2.2)) > 1e-3


def test_png_round_trip_known_values(tmp_path):
    levels = [0.0, 0.0031308, 0.5, 1.0]
    rgba = np.zeros((2, 4, 4), np.float32)
    for j, v in enumerate(levels):
        rgba[0, j] = [v, v, v, 1.0]                           # opaque
        rgba[1, j] = [v * 0.5, 0.0, 0.0, 0.5]                 # premultiplied, alpha 0.5
    path = tmp_path / "out.png"
    write_png(path, rgba)
    img = read_png(path)
    assert img.dtype == np.uint8 and img.shape == (2, 4, 4)
    expect = [int(round(srgb_ref(v) * 255)) for v in levels]
    assert expect == [0, 10, 188, 255]
    np.testing.assert_array_equal(img[0, :, 0], expect)
    np.testing.assert_array_equal(img[0, :, 1], expect)
    np.testing.assert_array_equal(img[0, :, 3], 255)
    np.testing.assert_array_equal(img[1, :, 0], expect)       # un-premultiplied colour
    np.testing.assert_array_equal(img[1, :, 1], 0)
    np.testing.assert_array_equal(img[1, :, 3], 128)          # alpha kept (linear)
    assert leftovers(tmp_path) == []


def test_png_random_image_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    rgba = rng.random((33, 17, 4)).astype(np.float32)
    rgba[..., :3] *= rgba[..., 3:]
    rgba[3, 4] = 0.0                                          # fully transparent pixel
    write_png(tmp_path / "r.png", rgba)
    img = read_png(tmp_path / "r.png")
    np.testing.assert_array_equal(img, image_io.png_pixels(rgba))
    assert list(img[3, 4]) == [0, 0, 0, 0]
    # colour: un-premultiplied then sRGB
    a = rgba[..., 3:].astype(np.float64)
    straight = np.where(a > 0, rgba[..., :3] / np.where(a > 0, a, 1), 0)
    ref = np.rint(np.clip(linear_to_srgb(np.clip(straight, 0, 1)), 0, 1) * 255)
    assert np.abs(img[..., :3].astype(int) - ref).max() <= 1


def test_png_background_and_clipping(tmp_path):
    rgba = np.array([[[0.0, 0.0, 0.0, 0.0], [0.25, 0.25, 0.25, 0.5], [4.0, -1.0, 0.5, 1.0]]],
                    np.float32)
    write_png(tmp_path / "bg.png", rgba, background=(1.0, 0.0, 0.5))
    img = read_png(tmp_path / "bg.png")
    np.testing.assert_array_equal(img[..., 3], 255)
    assert list(img[0, 0, :3]) == [255, 0, round(srgb_ref(0.5) * 255)]
    assert img[0, 1, 0] == round(srgb_ref(0.75) * 255)
    assert list(img[0, 2, :3]) == [255, 0, 188]


def test_png_is_valid_png(tmp_path):
    rgba, _ = sample_image()
    write_png(tmp_path / "v.png", rgba)
    data = (tmp_path / "v.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h, depth, ctype = struct.unpack(">IIBB", data[16:26])
    assert (w, h, depth, ctype) == (7, 5, 8, 6)
    assert b"sRGB" in data and data.endswith(b"IEND\xaeB`\x82")


def test_read_png_filters(tmp_path):
    """The decoder handles all five filter types (cross-check against raw pixels)."""
    rng = np.random.default_rng(2)
    px = rng.integers(0, 256, (5, 3, 4), dtype=np.uint8)
    rows = px.reshape(5, 12).astype(int)
    lines = []
    prev = np.zeros(12, int)
    for y, ft in enumerate([0, 1, 2, 3, 4]):
        cur = rows[y]
        left = np.concatenate([np.zeros(4, int), cur[:-4]])
        upleft = np.concatenate([np.zeros(4, int), prev[:-4]])
        if ft == 0:
            pred = np.zeros(12, int)
        elif ft == 1:
            pred = left
        elif ft == 2:
            pred = prev
        elif ft == 3:
            pred = (left + prev) // 2
        else:
            p = left + prev - upleft
            pa, pb, pc = abs(p - left), abs(p - prev), abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, upleft))
        lines.append(bytes([ft]) + bytes(((cur - pred) % 256).astype(np.uint8)))
        prev = cur
    ihdr = struct.pack(">IIBBBBB", 3, 5, 8, 6, 0, 0, 0)
    data = (b"\x89PNG\r\n\x1a\n" + image_io._png_chunk(b"IHDR", ihdr)
            + image_io._png_chunk(b"IDAT", zlib.compress(b"".join(lines)))
            + image_io._png_chunk(b"IEND", b""))
    (tmp_path / "f.png").write_bytes(data)
    np.testing.assert_array_equal(read_png(tmp_path / "f.png"), px)


def test_png_rejects_nan(tmp_path):
    rgba, _ = sample_image()
    rgba[1, 1, 3] = np.nan
    with pytest.raises(ValueError):
        write_png(tmp_path / "n.png", rgba)
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------ atomicity, dirs, dispatch


@pytest.mark.parametrize("ext", ["png", "exr"])
def test_atomic_failure_keeps_old_file(tmp_path, monkeypatch, ext):
    rgba, depth = sample_image()
    path = tmp_path / f"img.{ext}"
    write_image(path, rgba, depth)
    old = path.read_bytes()

    def boom(fd):
        raise OSError("disk on fire")            # after the data went to the temp file

    monkeypatch.setattr(image_io.os, "fsync", boom)
    with pytest.raises(OSError, match="disk on fire"):
        write_image(path, rgba * 0.5, depth)
    assert path.read_bytes() == old
    assert sorted(os.listdir(tmp_path)) == [path.name]


def test_atomic_failure_mid_write(tmp_path):
    path = tmp_path / "x.png"
    path.write_bytes(b"old contents")

    def half(f):
        f.write(b"partial")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        image_io._atomic_write(path, half)
    assert path.read_bytes() == b"old contents"
    assert os.listdir(tmp_path) == ["x.png"]


def test_atomic_failure_inside_exr_library(tmp_path, monkeypatch):
    rgba, depth = sample_image()
    path = tmp_path / "y.exr"
    write_exr(path, rgba, depth)
    old = path.read_bytes()

    def fail(tmp, channels):
        with open(tmp, "wb") as f:
            f.write(b"\x76\x2f\x31\x01 half an exr")
        raise RuntimeError("encoder crashed")

    monkeypatch.setattr(image_io, "_exr_write_file", fail)
    with pytest.raises(RuntimeError):
        write_exr(path, rgba, depth)
    assert path.read_bytes() == old
    assert os.listdir(tmp_path) == ["y.exr"]


def test_temp_file_in_same_directory(tmp_path, monkeypatch):
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append((src, dst))
        return real_replace(src, dst)

    monkeypatch.setattr(image_io.os, "replace", spy)
    rgba, depth = sample_image()
    write_png(tmp_path / "s.png", rgba)
    (src, dst), = seen
    assert os.path.dirname(src) == str(tmp_path)
    assert os.path.basename(src).startswith(".s.png.tmp")
    assert dst == str(tmp_path / "s.png")


def test_creates_parent_dirs(tmp_path):
    rgba, depth = sample_image()
    write_image(tmp_path / "a" / "b" / "c.exr", rgba, depth)
    write_image(tmp_path / "a" / "d" / "c.png", rgba, depth)
    assert (tmp_path / "a" / "b" / "c.exr").is_file()
    assert read_png(tmp_path / "a" / "d" / "c.png").shape == (5, 7, 4)
    assert oct(os.stat(tmp_path / "a" / "d" / "c.png").st_mode & 0o777) == oct(0o644)


def test_write_image_dispatch_and_bad_extension(tmp_path):
    rgba, depth = sample_image()
    write_image(tmp_path / "UP.EXR", rgba, depth)
    assert set(read_exr(tmp_path / "UP.EXR")) == {"R", "G", "B", "A", "Z"}
    for name in ("x.jpg", "x.tiff", "noext"):
        with pytest.raises(ValueError) as e:
            write_image(tmp_path / name, rgba, depth)
        assert ".exr" in str(e.value) and ".png" in str(e.value)
    assert sorted(os.listdir(tmp_path)) == ["UP.EXR"]
