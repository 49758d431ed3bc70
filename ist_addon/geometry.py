"""Per-texel geometry: texel positions, light and view directions, reflectance samples.

Section "Frame and pixel model" of docs/capture-format.md: texel (r, c) lies at
x = ((c + 0.5)/W - 0.5) * size_m[0], y = (0.5 - (r + 0.5)/H) * size_m[1], z = 0, and
pixel = f_r(wi, wo) * E * cos(theta_i) with theta_i measured from +z.
"""

from dataclasses import dataclass

import numpy as np

from .errors import CaptureError


@dataclass
class Observation:
    """Reflectance samples of one image over a block of rows (N texels, row-major)."""

    rows: slice
    wi: np.ndarray      # (N,3) float32, unit vector toward the light
    wo: np.ndarray      # (N,3) float32, unit vector toward the camera
    cos_i: np.ndarray   # (N,) float32, cos(theta_i)
    cos_o: np.ndarray   # (N,) float32, cos(theta_o)
    E: np.ndarray       # (N,3) float32, irradiance at normal incidence
    f_r: np.ndarray     # (N,3) float32, pixel / (E cos theta_i); 0 where conf is 0
    conf: np.ndarray    # (N,3) float32 in [0, 1]

    @property
    def n(self):
        return self.wi.shape[0]


def _size(capture):
    if capture.size_m is not None:
        return capture.size_m
    if capture.all_distant:
        return (1.0, 1.0)   # positions do not matter when every texel sees the same directions
    raise CaptureError(capture.path, "size_m is required when a light or camera is a position")


def _rows(capture, rows):
    if rows is None:
        return slice(0, capture.height)
    if isinstance(rows, range):
        rows = slice(rows.start, rows.stop, rows.step)
    if not isinstance(rows, slice):
        raise TypeError(f"rows must be a slice of image rows, got {type(rows).__name__}")
    start, stop, step = rows.indices(capture.height)
    if step != 1:
        raise ValueError("rows must be a contiguous slice (step 1)")
    return slice(start, max(start, stop))


def plane_positions(height, width, size_m, rows=None):
    """(n_rows, width, 3) float64 texel centres of a height x width grid on the sample
    plane of size size_m (meters), for image rows `rows` (a slice; all by default)."""
    sx, sy = size_m
    rs = rows if rows is not None else slice(0, height)
    r = np.arange(rs.start, rs.stop, dtype=np.float64)
    c = np.arange(width, dtype=np.float64)
    pos = np.zeros((r.size, width, 3), dtype=np.float64)
    pos[..., 0] = (((c + 0.5) / width - 0.5) * sx)[None, :]
    pos[..., 1] = ((0.5 - (r + 0.5) / height) * sy)[:, None]
    return pos


def texel_positions(capture, rows=None):
    """(H,W,3) float64 texel centres in the sample frame, meters (or only `rows`)."""
    return plane_positions(capture.height, capture.width, _size(capture), _rows(capture, rows))


def directions(emitter, positions):
    """Unit directions (N,3) float64 from each position toward the emitter, and the
    distance (N,) for a point emitter (None for a distant one)."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if emitter.kind == "distant":
        v = np.asarray(emitter.vec, dtype=np.float64)
        v = v / np.linalg.norm(v)
        return np.broadcast_to(v, pos.shape).copy(), None
    if emitter.kind != "point":
        raise ValueError(f"unknown emitter kind {emitter.kind!r}")
    d = np.asarray(emitter.vec, dtype=np.float64)[None, :] - pos
    r = np.linalg.norm(d, axis=1)
    return d / np.maximum(r, 1e-300)[:, None], r


def unit_normals(normals):
    """(N, 3) float64 normals divided by their length (0 where it is 0), as observe uses them."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def observe(capture, entry, rgb, valid, rows=None, normals=None, unit=False):
    """Reflectance samples f_r = pixel / (E cos theta_i) of one image (docs/capture-format.md,
    "Pixel model"), with confidence 0 where saturated, where the light or the camera is
    below the horizon (cos <= 0), outside the mask, or in a channel the light does not emit.

    rgb, valid: the whole image (H,W,3) from capture.read_image, or just the `rows` block.
    normals: optional (N,3) per-texel normals; cosines are then measured from them
    instead of +z. unit: the normals are unit_normals already (a stream of images over
    the same rows normalizes them once).
    """
    rs = _rows(capture, rows)
    nrow = rs.stop - rs.start
    W = capture.width
    rgb = np.asarray(rgb)
    valid = np.asarray(valid)
    if rgb.shape[0] == capture.height and nrow != capture.height:
        rgb, valid = rgb[rs], valid[rs]
    if rgb.shape != (nrow, W, 3) or valid.shape != rgb.shape:
        raise ValueError(f"rgb/valid must be ({capture.height} or {nrow}, {W}, 3), "
                         f"got {rgb.shape} and {valid.shape}")
    N = nrow * W
    size = _size(capture)                              # (refuses a missing size_m)
    if entry.light.kind == "distant" and entry.view.kind == "distant":
        pos = np.broadcast_to(0.0, (N, 3))             # distant: positions do not matter
    else:
        pos = plane_positions(capture.height, W, size, rs).reshape(N, 3)
    wi, r = directions(entry.light, pos)
    wo, _ = directions(entry.view, pos)
    if normals is None:
        cos_i, cos_o = wi[:, 2], wo[:, 2]
    else:
        n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        if n.shape[0] != N:
            raise ValueError(f"normals must be ({N}, 3) for these rows, got {n.shape}")
        if not unit:
            n = unit_normals(n)
        cos_i, cos_o = np.einsum("ij,ij->i", wi, n), np.einsum("ij,ij->i", wo, n)
    I = np.asarray(entry.intensity, dtype=np.float64)
    E = I if r is None else I[None, :] / (r * r)[:, None]     # (3,) or (N, 3)
    lit = (cos_i > 0) & (cos_o > 0)
    # A colour channel the light does not emit (E = 0) carries no information either.
    ok = valid.reshape(N, 3) & lit[:, None] & capture.mask[rs].reshape(N, 1) & (E > 0)
    pixel = rgb.reshape(N, 3)
    denom = (np.where(E > 0, E, 1.0) * np.where(lit, cos_i, 1.0)[:, None]).astype(np.float32)
    f_r = np.where(ok, pixel / denom, np.float32(0)).astype(np.float32)
    return Observation(
        rows=rs,
        wi=wi.astype(np.float32),
        wo=wo.astype(np.float32),
        cos_i=cos_i.astype(np.float32),
        cos_o=cos_o.astype(np.float32),
        E=np.ascontiguousarray(np.broadcast_to(E, (N, 3)), dtype=np.float32),
        f_r=f_r,
        conf=ok.astype(np.float32),
    )


def row_blocks(capture, max_texels=1 << 18):
    """Slices of rows covering the image with at most about max_texels texels each."""
    step = max(1, max_texels // max(1, capture.width))
    return [slice(r, min(r + step, capture.height)) for r in range(0, capture.height, step)]
