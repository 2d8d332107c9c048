"""Output images: OpenEXR (float32 R, G, B, A, Z) and an 8-bit sRGB PNG view.

Every writer is atomic: the data goes to a temporary file ``.<name>.tmpXXXX`` in the target's
directory, is flushed and fsync'ed, then ``os.replace``'d onto the target.  On any error the
temporary file is removed and an existing target is left untouched.  Missing parent
directories are created.  Row 0 of every array is the TOP row of the image.  NaN or infinite
input raises ValueError (a silently wrong image is never written).
"""

import errno
import os
import struct
import tempfile
import zlib

import numpy as np

__all__ = ["write_exr", "read_exr", "write_png", "read_png", "write_image", "linear_to_srgb",
           "SUPPORTED_EXTENSIONS"]

SUPPORTED_EXTENSIONS = (".exr", ".png")


# --------------------------------------------------------------------------- helpers


def linear_to_srgb(x):
    """The sRGB OETF (IEC 61966-2-1): 12.92 x below 0.0031308, 1.055 x^(1/2.4) - 0.055 above.

    Values are not clipped (x > 1 gives > 1; negative x follows the linear segment)."""
    x = np.asarray(x, dtype=np.float64)
    hi = 1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055
    return np.where(x <= 0.0031308, 12.92 * x, hi)


def _real_finite(a, name):
    """a as float32, or ValueError if it is not real and finite."""
    if not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
        raise ValueError(f"{name} must be real numbers, not {a.dtype}")
    a = a.astype(np.float32)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


def _check_rgba(rgba):
    rgba = np.asarray(rgba)
    if rgba.ndim != 3 or rgba.shape[2] != 4 or rgba.shape[0] == 0 or rgba.shape[1] == 0:
        raise ValueError(f"rgba must have shape (H, W, 4), not {rgba.shape}")
    return _real_finite(rgba, "rgba")


def _check_depth(depth, shape):
    depth = np.asarray(depth)
    if depth.shape != tuple(shape):
        raise ValueError(f"depth must have shape {tuple(shape)}, not {depth.shape}")
    return _real_finite(depth, "depth")


def _target_mode(path):
    try:
        return os.stat(path).st_mode & 0o7777
    except OSError:
        return 0o644


def _atomic_write(path, write_fn, by_path=False):
    """Atomically create ``path``.

    ``write_fn(f)`` writes into an open binary file object, or, with ``by_path=True``,
    ``write_fn(tmp_path)`` writes the temporary file by name (for libraries that open files
    themselves).  The temporary file is fsync'ed, then renamed onto ``path``."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".tmp", dir=directory)
    try:
        if by_path:
            os.close(fd)
            fd = None
            write_fn(tmp)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        else:
            with os.fdopen(fd, "wb") as f:
                fd = None
                write_fn(f)
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, _target_mode(path))
        os.replace(tmp, path)
    except BaseException:
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:                                   # make the rename itself durable (POSIX only)
        dfd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


# --------------------------------------------------------------------------- EXR


def _exr_write_file(tmp, channels):
    import OpenEXR

    if hasattr(OpenEXR, "File"):                      # OpenEXR >= 3.3 Python API
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
                  "lineOrder": OpenEXR.INCREASING_Y}
        OpenEXR.File(header, channels).write(tmp)
        return
    import Imath                                      # legacy API (OpenEXR < 3.3)

    h, w = next(iter(channels.values())).shape
    header = OpenEXR.Header(w, h)
    pt = Imath.Channel(Imath.PixelType(Imath.PixelType.FLOAT))
    header["channels"] = {name: pt for name in channels}
    header["compression"] = Imath.Compression(Imath.Compression.ZIP_COMPRESSION)
    out = OpenEXR.OutputFile(tmp, header)
    try:
        out.writePixels({name: np.ascontiguousarray(a).tobytes() for name, a in channels.items()})
    finally:
        out.close()


def write_exr(path, rgba, depth):
    """Write a single-part scanline EXR: float32 channels R, G, B, A, Z, ZIP compression.

    ``rgba`` (H, W, 4) premultiplied linear, ``depth`` (H, W); row 0 = top of the image."""
    rgba = _check_rgba(rgba)
    depth = _check_depth(depth, rgba.shape[:2])
    channels = {name: np.ascontiguousarray(rgba[:, :, i]) for i, name in enumerate("RGBA")}
    channels["Z"] = np.ascontiguousarray(depth)
    _atomic_write(path, lambda tmp: _exr_write_file(tmp, channels), by_path=True)


def read_exr(path):
    """Read an EXR written by write_exr -> {channel name: (H, W) float32}."""
    import OpenEXR

    path = os.fspath(path)
    if hasattr(OpenEXR, "File"):
        f = OpenEXR.File(path, separate_channels=True)
        return {name: np.asarray(ch.pixels, dtype=np.float32)
                for name, ch in f.channels().items()}
    import Imath

    f = OpenEXR.InputFile(path)
    try:
        header = f.header()
        dw = header["dataWindow"]
        w, h = dw.max.x - dw.min.x + 1, dw.max.y - dw.min.y + 1
        pt = Imath.PixelType(Imath.PixelType.FLOAT)
        return {name: np.frombuffer(f.channel(name, pt), dtype=np.float32).reshape(h, w).copy()
                for name in header["channels"]}
    finally:
        f.close()


# --------------------------------------------------------------------------- PNG


def _png_chunk(kind, data):
    body = kind + data
    return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def _to_srgb8(x):
    return np.rint(np.clip(linear_to_srgb(np.clip(x, 0.0, 1.0)), 0.0, 1.0) * 255.0).astype(np.uint8)


def png_pixels(rgba, background=None):
    """(H, W, 4) premultiplied linear -> (H, W, 4) uint8 sRGB as write_png stores it.

    Without ``background``: colour un-premultiplied (colour / alpha, 0 where alpha == 0),
    clipped to [0, 1], sRGB encoded; alpha stored linearly.  With ``background`` (linear RGB
    triple or one grey value): composited over it in linear light, alpha = 255."""
    rgba = _check_rgba(rgba).astype(np.float64)
    rgb, a = rgba[:, :, :3], np.clip(rgba[:, :, 3:4], 0.0, 1.0)
    out = np.empty(rgba.shape, dtype=np.uint8)
    if background is None:
        with np.errstate(divide="ignore", invalid="ignore"):
            straight = np.where(a > 0, rgb / np.where(a > 0, a, 1.0), 0.0)
        out[:, :, :3] = _to_srgb8(straight)
        out[:, :, 3] = np.rint(a[:, :, 0] * 255.0).astype(np.uint8)
    else:
        bg = np.broadcast_to(np.asarray(background, dtype=np.float64), (3,))
        if not np.all(np.isfinite(bg)):
            raise ValueError("background contains NaN or infinite values")
        out[:, :, :3] = _to_srgb8(rgb + (1.0 - a) * bg)
        out[:, :, 3] = 255
    return out


def encode_png(pixels):
    """uint8 (H, W, 4) -> PNG bytes (RGBA, 8 bit, sRGB chunk, filter Up on every row)."""
    h, w, _ = pixels.shape
    rows = pixels.reshape(h, w * 4)
    filtered = np.empty((h, 1 + w * 4), dtype=np.uint8)
    filtered[:, 0] = 2                                              # filter type Up
    filtered[0, 1:] = rows[0]
    filtered[1:, 1:] = rows[1:] - rows[:-1]                        # uint8 arithmetic wraps
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    return b"".join([
        b"\x89PNG\r\n\x1a\n",
        _png_chunk(b"IHDR", ihdr),
        _png_chunk(b"sRGB", b"\x00"),
        _png_chunk(b"IDAT", zlib.compress(filtered.tobytes(), 6)),
        _png_chunk(b"IEND", b""),
    ])


def write_png(path, rgba, background=None):
    """Write the 8-bit sRGB RGBA PNG view of premultiplied linear ``rgba`` (see png_pixels)."""
    data = encode_png(png_pixels(rgba, background))
    _atomic_write(path, lambda f: f.write(data))


def read_png(path):
    """Minimal PNG decoder for what write_png makes: 8-bit RGBA or RGB, non-interlaced,
    filters None/Sub/Up/Average/Paeth.  Returns (H, W, 4) uint8 (alpha 255 for RGB)."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG file")
    pos, idat, ihdr = 8, [], None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])
        if zlib.crc32(kind + body) & 0xFFFFFFFF != crc:
            raise ValueError(f"{path}: bad CRC in chunk {kind!r}")
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + n
    if ihdr is None:
        raise ValueError(f"{path}: no IHDR chunk")
    w, h, depth, ctype, _, _, interlace = ihdr
    if depth != 8 or ctype not in (2, 6) or interlace != 0:
        raise ValueError(f"{path}: unsupported PNG (bit depth {depth}, colour type {ctype}, "
                         f"interlace {interlace})")
    bpp = 4 if ctype == 6 else 3
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8).reshape(h, 1 + w * bpp)
    out = np.zeros((h, w * bpp), dtype=np.uint8)
    prev = np.zeros(w * bpp, dtype=np.uint8)
    for y in range(h):
        ft, line = raw[y, 0], raw[y, 1:]
        if ft == 0:
            cur = line.copy()
        elif ft == 1:
            cur = (np.cumsum(line.reshape(w, bpp), axis=0, dtype=np.uint64) % 256)
            cur = cur.astype(np.uint8).reshape(-1)
        elif ft == 2:
            cur = line + prev
        elif ft in (3, 4):
            cur = np.zeros_like(line)
            lp = [int(v) for v in prev]
            cl = [0] * len(line)
            for i, v in enumerate(line.tolist()):
                a = cl[i - bpp] if i >= bpp else 0
                b = lp[i]
                if ft == 3:
                    pred = (a + b) // 2
                else:
                    c = lp[i - bpp] if i >= bpp else 0
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                cl[i] = (v + pred) & 0xFF
            cur = np.array(cl, dtype=np.uint8)
        else:
            raise ValueError(f"{path}: bad filter type {ft}")
        out[y] = cur
        prev = cur
    img = out.reshape(h, w, bpp)
    if bpp == 3:
        img = np.concatenate([img, np.full((h, w, 1), 255, dtype=np.uint8)], axis=2)
    return img


# --------------------------------------------------------------------------- dispatch


def check_writable(path):
    """Raise OSError (its filename the output's path) unless ``path`` can be written as the
    writers do it, changing nothing: not a folder itself; its folder, when it exists, takes a
    temporary file (created and removed); when it does not, the nearest folder that does
    exist is writable (the writers make the missing ones).  For callers that render first and
    write after: a long render should not end in a path it cannot write."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise IsADirectoryError(errno.EISDIR, "is a folder", path)
    directory = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(directory):
        try:
            fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".tmp", dir=directory)
        except OSError as e:
            raise type(e)(e.errno, e.strerror, path) from None
        os.close(fd)
        os.unlink(tmp)
        return
    up = directory
    while not os.path.exists(up):
        up = os.path.dirname(up)
    if not os.path.isdir(up):
        raise NotADirectoryError(errno.ENOTDIR, "a folder on its path is a file", path)
    if not os.access(up, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, f"cannot make folders in {up!r}", path)


def write_image(path, rgba, depth=None):
    """Write by extension: ``.exr`` (R, G, B, A, Z; depth required) or ``.png`` (sRGB view)."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext == ".exr":
        if depth is None:
            raise ValueError("writing an .exr needs a depth array")
        write_exr(path, rgba, depth)
    elif ext == ".png":
        write_png(path, rgba)
    else:
        raise ValueError(f"unsupported image extension {ext or '(none)'!r} for {os.fspath(path)!r}; "
                         f"supported: {', '.join(SUPPORTED_EXTENSIONS)}")
