"""Photographs to linear radiance with a per-pixel trust (issue 14, item 5).

`decode(photo)` gives (rgb, trust): rgb float32 (rows, cols, 3) linear values already
divided by the photo's exposure, trust float32 (rows, cols) in [0, 1]:

- camera RAW (raw_capture.RAW_SUFFIXES) through rawpy (LibRaw): demosaiced linear camera
  RGB, no gamma, no auto-brightness, 16 bits, the capture's white balance or the camera's
  own multipliers; a channel at or above the white level is saturated (trust 0);
- 16-bit (or wider) integer images through OpenImageIO as linear codes; a channel at the
  maximum code is saturated;
- float images (EXR, HDR) as linear, trust 1;
- 8-bit images (JPEG, 8-bit PNG) as sRGB, with trust SRGB_TRUST (the tone curve of a
  camera JPEG is seldom exactly sRGB).

`merge(photos)` merges an exposure bracket into one linear HDR image, the Debevec-Malik
weighted mean of value / exposure: each pixel's weight is its code-value hat (zero at
saturation, small near the noise floor); a pixel's trust is that of its best unclipped
photo, so a texel saturated in every photo has trust 0.
"""

import numpy as np

from ..errors import ISTError, path_name
from ..imageio import ImageReadError, read_pixels, srgb_to_linear
from .raw_capture import RAW_SUFFIXES

SRGB_TRUST = 0.5        # 8-bit sRGB photos: lower confidence than linear ones
NOISE_FLOOR = 0.002     # code fraction below which a photo is mostly noise
SATURATION = 0.98       # RAW: fraction of the white level taken as clipped


def _channels(a, op):
    """op (np.minimum / np.maximum / np.logical_or) over the channels of (rows, cols, 3):
    three planes, much faster than a strided reduction along axis 2."""
    return op(op(a[..., 0], a[..., 1]), a[..., 2])


def _pixel_hat(code, clipped):
    """(rows, cols) float32 bracket weight of a pixel of normalized codes (rows, cols, 3)
    in [0, 1]: the smallest over its channels of a hat that rises from the noise floor
    (NOISE_FLOOR to 0.05), falls to 0 at full scale (0.95 to 1), with a floor of 1e-3 (a
    dark photo still counts when it is all we have); 0 when a channel is saturated
    (clipped). The rising part is non-decreasing and the falling part non-increasing in
    the code, so the smallest hat is the rising part at the smallest channel against the
    falling part at the largest: computed once per pixel, not per channel."""
    f32 = np.float32
    lo = _channels(code, np.minimum)
    lo -= f32(NOISE_FLOOR)
    lo /= f32(0.05 - NOISE_FLOOR)
    hi = _channels(code, np.maximum)
    np.subtract(f32(1.0), hi, out=hi)
    hi /= f32(0.05)
    w = np.minimum(lo, hi, out=lo)
    np.clip(w, f32(1e-3), f32(1.0), out=w)   # the floor: a dark photo still counts
    w[clipped] = 0.0
    return w


def _raw(path, white_balance):
    try:
        import rawpy
    except ImportError as exc:           # pragma: no cover - a broken install
        raise ISTError(f"rawpy is not installed ({exc}); pip install -r requirements.txt") from None
    try:
        with rawpy.imread(str(path)) as raw:
            kw = dict(gamma=(1, 1), no_auto_bright=True, output_bps=16,
                      output_color=rawpy.ColorSpace.raw, user_flip=0,
                      highlight_mode=rawpy.HighlightMode.Clip)
            if white_balance is not None:
                g = float(white_balance[1])
                kw["user_wb"] = [float(white_balance[0]) / g, 1.0, float(white_balance[2]) / g, 1.0]
            else:
                kw["use_camera_wb"] = True
            rgb16 = raw.postprocess(**kw)
    except (rawpy.LibRawError, OSError) as exc:
        raise ISTError(f"{path_name(path)}: cannot decode the RAW file ({exc})") from None
    code = rgb16.astype(np.float32) / 65535.0
    # Multipliers above 1 push clipped sensor values past 65535: clipped either way.
    return code, code >= SATURATION


def read_photo(path, white_balance=None):
    """(code, saturated, linear, trust) of one photo: code float32 (rows, cols, 3), values
    in [0, 1] for integer data (linear or sRGB codes), raw floats otherwise."""
    if path.suffix.lower() in RAW_SUFFIXES:
        code, sat = _raw(path, white_balance)
        return code, sat, code, 1.0
    try:
        img = read_pixels(path)
    except ImageReadError as exc:
        raise ISTError(f"{path_name(path)}: {exc.problem}") from None
    if not img.header.is_integer:
        rgb = np.nan_to_num(img.rgb, nan=0.0, posinf=0.0, neginf=0.0)
        np.maximum(rgb, 0.0, out=rgb)
        return None, np.zeros(rgb.shape, bool), rgb, 1.0
    sat = ~img.valid
    if img.header.max_code <= 255:
        return img.rgb, sat, srgb_to_linear(img.rgb), SRGB_TRUST
    return img.rgb, sat, img.rgb, 1.0


def merge(photos, white_balance=None):
    """(rgb, trust) of a bracket (or one photo): raw_capture.Photo list, values / exposure."""
    num = den = trust = None
    shape = None
    for ph in photos:
        code, sat, lin, file_trust = read_photo(ph.path, white_balance)
        if shape is None:
            shape = lin.shape
        elif lin.shape != shape:
            raise ISTError(f"{path_name(ph.path)}: {lin.shape[1]}x{lin.shape[0]} differs from the "
                           f"bracket's first photo ({shape[1]}x{shape[0]})")
        clipped = _channels(sat, np.logical_or)
        w = np.ones(shape[:2], np.float32) if code is None else _pixel_hat(code, clipped)
        w *= np.float32(file_trust)
        t = np.where(clipped, np.float32(0), np.float32(file_trust))
        v = np.asarray(lin, np.float32)
        v *= (w / np.float32(ph.exposure))[..., None]      # in place: lin is ours
        if num is None:
            num, den, trust = v, w, t
        else:
            num += v
            den += w
            np.maximum(trust, t, out=trust)
    # rgb = num / den, 0 where no photo counts.
    scale = np.divide(np.float32(1.0), den, out=np.zeros_like(den), where=den > 0)
    num *= scale[..., None]
    # Trust: the best photo's (1 linear, SRGB_TRUST sRGB); 0 where every photo is clipped.
    return num, trust.astype(np.float32)
