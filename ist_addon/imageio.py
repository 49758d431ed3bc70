"""Image reading and writing. Every image goes through OpenImageIO; EXR writing uses OpenEXR.

Reading returns float32 RGB plus a per-channel `valid` mask: for integer formats a
channel at the maximum code value (255, 65535, ...) is saturated and marked invalid.
Gray is replicated to RGB and alpha is ignored. No colour conversion happens here
(OpenImageIO's colour-space tag is ignored; see srgb_to_linear).
"""

import contextlib
import os
import stat
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import write_file
from .errors import PATH_LIMIT, ISTError, name

# Integer base types -> numpy dtype; value = maximum code value.
_INT_TYPES = {
    "uint8": (np.uint8, 255),
    "uint16": (np.uint16, 65535),
    "uint": (np.uint32, 4294967295),
    "int8": (np.int8, 127),
    "int16": (np.int16, 32767),
    "int": (np.int32, 2147483647),
}


class ImageReadError(ISTError):
    """An image cannot be read. `problem` is the text without the file name."""

    def __init__(self, file, problem):
        self.file, self.problem = str(file), problem
        super().__init__(f"{name(self.file, PATH_LIMIT)}: {problem}")


@dataclass(frozen=True)
class ImageHeader:
    width: int
    height: int
    nchannels: int
    channelnames: tuple
    format: str           # OIIO type name: 'uint8', 'uint16', 'half', 'float', ...
    alpha_channel: int    # -1 when none

    @property
    def is_integer(self):
        return self.format in _INT_TYPES

    @property
    def max_code(self):
        """Maximum code value of an integer format, None for float formats."""
        return _INT_TYPES[self.format][1] if self.is_integer else None


@dataclass
class ImageData:
    rgb: np.ndarray       # (H, W, 3) float32: integer codes / max_code, or raw floats
    valid: np.ndarray     # (H, W, 3) bool: False where an integer channel is saturated
                          # (read-only, shared, all True for float images)
    header: ImageHeader
    raw_max: float        # largest raw code (integer) or value (float) in the colour channels
    linear_ok: bool = True  # float images: every colour value finite and >= 0


def _quiet_stderr():
    """Silence C libraries (libpng, OpenEXR) that print to fd 2; OIIO's error text is kept."""
    return quiet_fd(sys.stderr)


@contextlib.contextmanager
def quiet_fd(stream):
    """Point the file descriptor under `stream` at /dev/null for the block (C code writes
    there directly); a stream without one is left alone."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    stream.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def oiio_module():
    import OpenImageIO as oiio
    return oiio


def _first_line(text, path=None):
    text = str(text)
    if path is not None:
        text = text.replace(str(path), Path(path).name)
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[0] if lines else "unknown error"


def _check_file(path):
    """A readable, non-empty regular file, or ImageReadError saying why not (before OIIO,
    whose text for an unreadable file is "not an OpenEXR file", and which would block
    on a FIFO)."""
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        raise ImageReadError(path, "image file not found") from None
    except OSError as exc:
        raise ImageReadError(path, f"cannot open image ({_os_reason(exc)})") from None
    except ValueError:
        raise ImageReadError(path, "file name contains a NUL byte") from None
    if not stat.S_ISREG(st.st_mode):
        raise ImageReadError(path, "not a regular file")
    if st.st_size == 0:
        raise ImageReadError(path, "image file is empty (0 bytes)")
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise ImageReadError(path, f"cannot open image ({_os_reason(exc)})") from None


def _os_reason(exc):
    if isinstance(exc, PermissionError):
        return "permission denied"
    text = exc.strerror or type(exc).__name__
    return text[:1].lower() + text[1:]


def _open(path):
    oiio = oiio_module()
    path = Path(path)
    _check_file(path)
    # Keep colour as stored: no premultiplication by alpha (alpha is ignored).
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise ImageReadError(path, f"cannot read image ({_first_line(oiio.geterror(), path)})")
    return inp


def _header(spec):
    return ImageHeader(
        width=spec.width,
        height=spec.height,
        nchannels=spec.nchannels,
        channelnames=tuple(spec.channelnames),
        format=str(spec.format),
        alpha_channel=spec.alpha_channel,
    )


# No image format compresses pixels more than this (deflate: ~1032:1); a header that
# declares more pixels than its file could hold is forged or truncated (a memory bomb).
MAX_COMPRESSION = 100_000


def _check_plausible(path, spec):
    raw = int(spec.width) * int(spec.height) * max(1, int(spec.nchannels)) * \
        max(1, int(spec.format.size()))
    size = os.stat(path).st_size
    if raw > MAX_COMPRESSION * max(size, 1):
        raise ImageReadError(path, f"header declares {spec.width}x{spec.height} pixels "
                                   f"({raw / 2**30:.1f} GiB) in a file of {size} bytes: the file "
                                   "is truncated or its header is wrong")


def read_header(path):
    """Open an image and return its ImageHeader without reading pixels (refused when the
    header declares more pixels than the file could hold)."""
    with _quiet_stderr():
        inp = _open(path)
        try:
            spec = inp.spec()
            if spec.depth > 1:
                raise ImageReadError(path, "volume images are not supported")
            _check_plausible(path, spec)
            return _header(spec)
        finally:
            inp.close()


def _color_channels(h):
    """Indices of the R, G, B channels (or the single gray channel), alpha excluded."""
    names = [n.split(".")[-1].upper() for n in h.channelnames]
    alpha = {i for i, n in enumerate(names) if n in ("A", "ALPHA")}
    if h.alpha_channel >= 0:
        alpha.add(h.alpha_channel)
    if all(c in names for c in "RGB"):
        return [names.index(c) for c in "RGB"]
    color = [i for i in range(h.nchannels) if i not in alpha]
    if not color:
        return None
    return [color[0]] * 3 if len(color) < 3 else color[:3]


def _all_true(shape):
    """A shared read-only all-True mask (float images have no saturated channel)."""
    shape = tuple(shape)
    m = _ALL_TRUE.get(shape)
    if m is None:
        m = np.ones(shape, dtype=bool)
        m.setflags(write=False)
        if len(_ALL_TRUE) > 8:
            _ALL_TRUE.clear()
        _ALL_TRUE[shape] = m
    return m


_ALL_TRUE = {}


def _read_rows(inp, spec, r0, r1, c0, c1, fmt):
    """Rows [r0, r1) of channels [c0, c1): read_scanlines, or for a tiled file the rows of
    tiles that cover them (read_scanlines on a tiled EXR crashes OpenImageIO 3.0)."""
    th = int(spec.tile_height) if spec.tile_width else 0
    if not th:
        return inp.read_scanlines(0, 0, r0, r1, 0, c0, c1, fmt)
    y0, y1 = r0 - r0 % th, min(spec.height, -(-r1 // th) * th)
    pix = inp.read_tiles(0, 0, 0, spec.width, y0, y1, 0, 1, c0, c1, fmt)
    return None if pix is None else np.asarray(pix).reshape(y1 - y0, spec.width, c1 - c0)[r0 - y0:r1 - y0]


def read_pixels(path, expect_size=None, rows=None):
    """Read one image as ImageData. expect_size=(width, height) is checked before reading.
    rows=(r0, r1): only those scanlines (OpenImageIO read_scanlines; the same values as
    the whole image's rows r0..r1-1, and raw_max / linear_ok over them only).

    Only the colour channels are decoded (one contiguous channel range when possible),
    half images at their native type and widened exactly to float32 by numpy, which is
    cheaper than OIIO's float conversion.  For float images `valid` is a shared
    read-only all-True array and `linear_ok` says whether every value is finite and >= 0
    (from one min and one max; check_linear gives the counts when it is False).
    """
    with _quiet_stderr():
        inp = _open(path)
        try:
            spec = inp.spec()
            h = _header(spec)
            if expect_size is not None and (h.width, h.height) != tuple(expect_size):
                raise ImageReadError(
                    path, f"image is {h.width}x{h.height}, expected {expect_size[0]}x{expect_size[1]}")
            chans = _color_channels(h)
            if chans is None:
                raise ImageReadError(path, "image has no colour channel (alpha only)")
            # Integer images are read at their native type so saturation stays exact.
            fmt = h.format if h.is_integer else ("half" if h.format == "half" else "float")
            if chans == list(range(chans[0], chans[0] + 3)):
                c0, c1, sel = chans[0], chans[0] + 3, None          # RGB: a channel range
            elif chans[0] == chans[1] == chans[2]:
                c0, c1, sel = chans[0], chans[0] + 1, [0, 0, 0]      # gray
            else:
                c0, c1, sel = 0, h.nchannels, chans
            if rows is None:
                pix, n_rows = inp.read_image(0, 0, c0, c1, fmt), h.height
            else:
                r0, r1 = int(rows[0]), int(rows[1])
                if not 0 <= r0 < r1 <= h.height:
                    raise ImageReadError(path, f"rows {r0}..{r1 - 1} outside the image's {h.height} rows")
                pix, n_rows = _read_rows(inp, spec, r0, r1, c0, c1, fmt), r1 - r0
            if pix is None or inp.has_error:
                raise ImageReadError(
                    path, f"cannot decode pixels, file truncated or corrupt ({_first_line(inp.geterror(), path)})")
        finally:
            inp.close()
    pix = np.asarray(pix).reshape(n_rows, h.width, c1 - c0)
    if sel is not None:
        pix = np.ascontiguousarray(pix[..., sel])
    linear_ok = True
    if h.is_integer:
        maxc = h.max_code
        valid = pix < maxc
        raw_max = float(pix.max()) if pix.size else 0.0
        rgb = pix.astype(np.float32)
        rgb *= np.float32(1.0 / maxc)
        if pix.dtype.kind == "i":
            valid &= pix >= 0
    else:
        rgb = pix.astype(np.float32, copy=False)
        if not (rgb.flags.c_contiguous and rgb.flags.writeable):
            rgb = np.array(rgb, dtype=np.float32)
        valid = _all_true(rgb.shape)
        raw_max = 0.0
        if rgb.size:
            lo, hi = float(rgb.min()), float(rgb.max())     # NaN propagates into both
            if np.isfinite(lo) and np.isfinite(hi):
                raw_max = max(hi, 0.0)
                linear_ok = lo >= 0
            else:
                raw_max = float(np.max(rgb, initial=0.0, where=np.isfinite(rgb)))
                linear_ok = False
    return ImageData(rgb=rgb, valid=valid, header=h, raw_max=raw_max, linear_ok=linear_ok)


def check_linear(path, rgb):
    """Refuse NaN, infinite or negative values in a float image, with counts."""
    n_nan = int(np.count_nonzero(np.isnan(rgb)))
    n_inf = int(np.count_nonzero(np.isinf(rgb)))
    n_neg = int(np.count_nonzero(rgb < 0))
    if n_nan or n_inf or n_neg:
        parts = [f"{n} {what}" for n, what in ((n_nan, "NaN"), (n_inf, "infinite"), (n_neg, "negative"))
                 if n]
        raise ImageReadError(path, f"{', '.join(parts)} pixel value(s) of {rgb.size} in a linear "
                                   "image (values must be finite and >= 0)")


def srgb_to_linear(v):
    """Exact IEC 61966-2-1 sRGB decoding of values in [0, 1] (float32 in, float32 out)."""
    v = np.asarray(v, dtype=np.float32)
    lo = v / np.float32(12.92)
    hi = np.power((np.maximum(v, 0.04045) + np.float32(0.055)) / np.float32(1.055), np.float32(2.4))
    return np.where(v <= 0.04045, lo, hi).astype(np.float32)


def linear_to_srgb(v):
    """Inverse of srgb_to_linear (for writing 8-bit previews and test fixtures)."""
    v = np.asarray(v, dtype=np.float64)
    lo = v * 12.92
    hi = 1.055 * np.power(np.maximum(v, 0.0031308), 1 / 2.4) - 0.055
    return np.where(v <= 0.0031308, lo, hi)


def write_exr(path, array):
    """Write float32 RGB (H,W,3) or single-channel (H,W) / (H,W,1) EXR atomically (OpenEXR)."""
    import OpenEXR
    a = np.asarray(array, dtype=np.float32)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 2:
        channels = {"Y": np.ascontiguousarray(a)}
    elif a.ndim == 3 and a.shape[2] == 3:
        channels = {"RGB": np.ascontiguousarray(a)}
    else:
        raise ValueError(f"write_exr: expected (H,W), (H,W,1) or (H,W,3), got {a.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    def write(tmp):
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)
    write_file(path, write)


def write_png(path, array, bits=8):
    """Write a PNG atomically through OpenImageIO.

    Float input is taken as code values in [0, 1] (clipped, no transfer curve applied);
    uint8 / uint16 input is written as is. Gray (H,W), RGB or RGBA.
    """
    oiio = oiio_module()
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"write_png: expected (H,W) or (H,W,C<=4), got {a.shape}")
    if a.dtype == np.uint8:
        fmt = "uint8"
    elif a.dtype == np.uint16:
        fmt = "uint16"
    else:
        if bits not in (8, 16):
            raise ValueError("write_png: bits must be 8 or 16")
        maxc = 255 if bits == 8 else 65535
        a = np.rint(np.clip(a.astype(np.float64), 0.0, 1.0) * maxc)
        a = a.astype(np.uint8 if bits == 8 else np.uint16)
        fmt = "uint8" if bits == 8 else "uint16"
    h, w, c = a.shape

    def write(tmp):
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise ISTError(f"{path}: cannot create PNG writer ({_first_line(oiio.geterror())})")
        spec = oiio.ImageSpec(w, h, c, fmt)
        ok = out.open(tmp, spec) and out.write_image(np.ascontiguousarray(a))
        err = out.geterror()
        out.close()
        if not ok:
            raise ISTError(f"{path}: cannot write PNG ({_first_line(err)})")
    write_file(path, write)
