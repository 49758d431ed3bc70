"""Per-texel observation stacks for the normal and tangent fits (Section 5).

A `Samples` holds, for N texels and M images, the irradiance-normalized radiance
I = pixel / E (so that I = f_r(wi, wo) * max(n.wi, 0) for the texel's own normal n),
its confidence, and the light and view directions.  It is built from a capture with
`gather_samples` (reading one image at a time) or directly from arrays (tests,
synthetic data).
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..capture import read_image
from ..errors import ISTError
from ..geometry import observe

GATHER_TILE = 64          # images gathered image-major before one write into the stacks


@dataclass
class Samples:
    wi: np.ndarray          # (M,3) shared by all texels, or (N,M,3); unit, toward the light
    wo: np.ndarray          # (M,3) or (N,M,3); unit, toward the camera
    I: np.ndarray           # (N,M,C) float32, pixel / E
    conf: np.ndarray        # (N,M,C) float32 in [0,1]; 0 = ignore
    index: np.ndarray       # (N,) flat texel indices into an (H,W) image
    shape: tuple            # (H, W)
    cos_ref: Optional[np.ndarray] = None   # (N,M) cosine used for f_r = I / cos_ref
    _gray: Optional[tuple] = field(default=None, init=False, repr=False, compare=False)

    @property
    def n_texels(self):
        return self.I.shape[0]

    @property
    def n_images(self):
        return self.I.shape[1]

    @property
    def shared_directions(self):
        return self.wi.ndim == 2 and self.wo.ndim == 2

    def take(self, sel):
        """The texels `sel` (indices or bool mask over the N texels) as a new Samples."""
        sel = np.asarray(sel)
        if sel.dtype == bool:
            sel = np.nonzero(sel)[0]
        pick = (lambda a: a if a is None or a.ndim == 2 else a[sel])
        return Samples(wi=pick(self.wi), wo=pick(self.wo), I=self.I[sel], conf=self.conf[sel],
                       index=self.index[sel], shape=self.shape,
                       cos_ref=None if self.cos_ref is None else self.cos_ref[sel])

    def subset(self, image):
        """Per texel the images `image` (N, K) only: a Samples with per-texel directions
        (N, K, 3) (normals/subset.py chooses them)."""
        image = np.asarray(image)
        rows = np.arange(self.n_texels)[:, None]
        pick = (lambda a: a[image] if a.ndim == 2 else a[rows, image])
        return Samples(wi=pick(self.wi), wo=pick(self.wo), I=self.I[rows, image],
                       conf=self.conf[rows, image], index=self.index, shape=self.shape,
                       cos_ref=None if self.cos_ref is None else self.cos_ref[rows, image])

    def images(self, cols):
        """The images `cols` (indices into the M) of every texel, as a new Samples."""
        pick = (lambda a: a[cols] if a.ndim == 2 else a[:, cols])
        return Samples(wi=pick(self.wi), wo=pick(self.wo), I=self.I[:, cols], conf=self.conf[:, cols],
                       index=self.index, shape=self.shape,
                       cos_ref=None if self.cos_ref is None else self.cos_ref[:, cols])

    def gray(self):
        """(Y, w): channel mean of I and a confidence that is 0 where any channel is 0
        (a sample with one saturated channel is dropped from the frame fit).  Computed
        once (a Samples is not modified after it is built); callers must not write to them."""
        if self._gray is None:
            Y = self.I.mean(axis=2, dtype=np.float64)
            w = self.conf.min(axis=2).astype(np.float64)
            self._gray = (Y, w)
        return self._gray

    def directions(self, rows):
        """(wi, wo) for a block of texel positions `rows` (a slice or index array)."""
        wi = self.wi if self.wi.ndim == 2 else self.wi[rows]
        wo = self.wo if self.wo.ndim == 2 else self.wo[rows]
        return np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64)


def unflatten(values, samples, fill=0.0):
    """Scatter per-texel values (N, ...) back to an (H, W, ...) image; `samples` is
    anything with .index (N,) flat indices and .shape (H, W) (Samples, WardFit)."""
    values = np.asarray(values)
    H, W = samples.shape
    out = np.full((H * W,) + values.shape[1:], fill, dtype=values.dtype)
    out[samples.index] = values
    return out.reshape((H, W) + values.shape[1:])


def gather_samples(capture, texels=None, keep_saturated=False, progress=None, rows=None):
    """Read every image of `capture` into a `Samples` over the masked texels.

    texels: optional (H,W) bool selection or flat indices (intersected with the mask).
    rows: optional slice of image rows: only those texels, and only those scanlines of
    each image are read (capture.read_image's rows; a block of the per-texel stages).
    Confidence is that of geometry.observe: 0 where saturated, below the horizon of
    the sample plane, or outside the mask.  I is 0 where the confidence is 0, unless
    keep_saturated: then I keeps pixel / E of every sample (a clipped value where
    saturated; for baselines that use them).  Memory: N x M x 3 float32 twice.
    """
    H, W = capture.height, capture.width
    keep = capture.mask.reshape(-1).copy()
    if texels is not None:
        t = np.asarray(texels)
        sel = np.zeros(H * W, dtype=bool)
        if t.dtype == bool:
            if t.size != H * W:
                raise ISTError(f"{capture.path}: texel selection has {t.size} entries, "
                               f"expected {H * W}")
            sel[:] = t.reshape(-1)
        else:
            sel[t.reshape(-1)] = True
        keep &= sel
    rs = slice(0, H) if rows is None else slice(rows.start, rows.stop)
    keep[:rs.start * W] = False
    keep[rs.stop * W:] = False
    index = np.nonzero(keep)[0]
    if index.size == 0:
        raise ISTError(f"{capture.path}: no texel selected (mask and selection are empty)")
    M, N = capture.n_images, index.size
    I = np.zeros((N, M, 3), dtype=np.float32)
    conf = np.zeros((N, M, 3), dtype=np.float32)
    cos_ref = np.zeros((N, M), dtype=np.float32)
    shared = capture.all_distant
    wi = np.zeros((M, 3) if shared else (N, M, 3), dtype=np.float32)
    wo = np.zeros_like(wi)
    at = index - rs.start * W                  # the texels in the rows read
    # GATHER_TILE images at a time image-major, then written into the texel-major
    # stacks as one tile: contiguous runs per texel instead of one strided scatter per
    # image (3x faster at 5,120 texels x 2,000 images)
    tile = [np.zeros((GATHER_TILE, N, 3), np.float32), np.zeros((GATHER_TILE, N, 3), np.float32),
            np.zeros((GATHER_TILE, N), np.float32)]
    for j, entry in enumerate(capture.entries):
        rgb, valid = read_image(capture, entry, rows=(rs.start, rs.stop))
        obs = observe(capture, entry, rgb, valid, rows=rs)
        k = j % GATHER_TILE
        if keep_saturated:
            tile[0][k] = rgb.reshape(-1, 3)[at] / obs.E[at]
        else:
            tile[0][k] = obs.f_r[at] * obs.cos_i[at, None]
        tile[1][k] = obs.conf[at]
        tile[2][k] = obs.cos_i[at]
        if shared:
            wi[j], wo[j] = obs.wi[0], obs.wo[0]
        else:
            wi[:, j], wo[:, j] = obs.wi[at], obs.wo[at]
        if k == GATHER_TILE - 1 or j == M - 1:
            j0 = j - k
            for dst, src in zip((I, conf, cos_ref), tile):
                dst[:, j0:j + 1] = np.swapaxes(src[:k + 1], 0, 1)
        if progress is not None:
            progress(j + 1, M)
    return Samples(wi=wi, wo=wo, I=I, conf=conf, index=index, shape=(H, W), cos_ref=cos_ref)
