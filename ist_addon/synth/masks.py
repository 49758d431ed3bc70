"""Material masks, normal and tangent maps for synthetic captures.

* `soft_weights`: K smooth noise fields (Gaussian-filtered white noise, seeded) turned
  into blending weights by a softmax, so the weights are in [0, 1] and sum to 1 at every
  texel (the Tree-1 weights T_t(u, v) of Section 3, with soft transitions).
* `halftone`: the printed-card variant.  Each texel gets exactly one material, chosen
  so that the local *density* of each material follows its soft weight: ordered
  dithering against a tiled 8x8 Bayer threshold matrix ('bayer'), or Floyd-Steinberg
  error diffusion of the K weights ('diffusion').  A factorization at texel resolution
  then sees hard masks, while a blurred view sees the soft weights, as with the
  halftoned inks of the paper's Season's Greetings card.
* `card`: soft blends of every material but one, and that one (the foil) halftoned.
* `emboss_normals`: normals of a height field (an embossed pattern) by central
  differences, in the sample frame (+x columns, +y up the rows, +z out).
* `swirl_tangents`: a rotating tangent field (circles around the centre, as on spun
  metal), orthogonalized to the normals.
"""

import numpy as np
from scipy import ndimage


def smooth_noise(shape, rng, scale):
    """Zero-mean, unit-variance noise with features about `scale` texels wide (periodic)."""
    f = ndimage.gaussian_filter(rng.standard_normal(shape), sigma=max(scale, 0.5), mode="wrap")
    f -= f.mean()
    s = f.std()
    return f / s if s > 0 else f


def soft_weights(shape, n_materials, rng, scale=None, sharpness=3.0):
    """(K, H, W) float32 weights in [0, 1] summing to 1 (softmax of smooth noise fields)."""
    H, W = shape
    scale = max(H, W) / 10.0 if scale is None else scale
    fields = np.stack([smooth_noise((H, W), rng, scale) for _ in range(n_materials)])
    z = sharpness * fields
    z -= z.max(axis=0, keepdims=True)
    e = np.exp(z)
    w = e / e.sum(axis=0, keepdims=True)
    return w.astype(np.float32)


def bayer_matrix(n=8):
    """n x n ordered-dither thresholds in (0, 1) (n a power of two)."""
    m = np.array([[0]])
    while m.shape[0] < n:
        m = np.block([[4 * m, 4 * m + 2], [4 * m + 3, 4 * m + 1]])
    return (m + 0.5) / m.size


def halftone(weights, method="bayer"):
    """One-hot (K, H, W) float32 masks whose local density follows `weights`."""
    K, H, W = weights.shape
    if method == "bayer":
        t = bayer_matrix(8)
        thr = np.tile(t, (H // 8 + 1, W // 8 + 1))[:H, :W]
        cum = np.cumsum(weights, axis=0)
        cum[-1] = 1.0 + 1e-6
        choice = np.argmax(cum > thr[None], axis=0)
    elif method == "diffusion":
        w = weights.astype(np.float64).copy()
        choice = np.zeros((H, W), dtype=np.int64)
        eye = np.eye(K)
        for r in range(H):
            for c in range(W):
                k = int(np.argmax(w[:, r, c]))
                choice[r, c] = k
                err = w[:, r, c] - eye[k]
                if c + 1 < W:
                    w[:, r, c + 1] += err * (7 / 16)
                if r + 1 < H:
                    if c > 0:
                        w[:, r + 1, c - 1] += err * (3 / 16)
                    w[:, r + 1, c] += err * (5 / 16)
                    if c + 1 < W:
                        w[:, r + 1, c + 1] += err * (1 / 16)
    else:
        raise ValueError(f"unknown halftone method {method!r}")
    return (choice[None] == np.arange(K)[:, None, None]).astype(np.float32)


def make_masks(shape, n_materials, rng, style="soft", foil=1):
    """'soft' | 'hard' (argmax) | 'halftone' (Bayer) | 'diffusion' | 'card' -> (K, H, W) float32.

    'card' is a printed greeting card: material `foil` is halftoned (Bayer dots, as
    foil is stamped), the others blend softly in the space the foil leaves.
    """
    w = soft_weights(shape, n_materials, rng)
    if style == "soft":
        return w
    if style == "card" and n_materials > 1:
        dots = halftone(w, "bayer")[foil]
        rest = np.delete(np.arange(n_materials), foil)
        out = np.zeros_like(w)
        share = w[rest] / np.maximum(w[rest].sum(axis=0, keepdims=True), 1e-12)
        out[rest] = share * (1.0 - dots)
        out[foil] = dots
        return out
    if style == "hard":
        return (np.argmax(w, axis=0)[None] == np.arange(n_materials)[:, None, None]).astype(np.float32)
    if style == "halftone":
        return halftone(w, "bayer")
    if style == "diffusion":
        return halftone(w, "diffusion")
    raise ValueError(f"unknown mask style {style!r} (soft, hard, halftone, diffusion, card)")


def emboss_normals(height, size_m):
    """(H, W, 3) float32 unit normals of height field `height` (metres) over size_m."""
    H, W = height.shape
    dx = size_m[0] / W
    dy = size_m[1] / H
    gx = np.gradient(height, axis=1) / dx          # d h / d x (x along columns)
    gy = -np.gradient(height, axis=0) / dy         # rows go down, +y goes up
    n = np.stack([-gx, -gy, np.ones_like(height)], axis=-1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def swirl_tangents(normals, turns=0.0):
    """(H, W, 3) float32 tangents circling the centre, orthogonal to `normals`."""
    H, W, _ = normals.shape
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    x = (x + 0.5) / W - 0.5
    y = 0.5 - (y + 0.5) / H
    a = np.arctan2(y, x) + np.pi / 2 + turns * 2 * np.pi * np.hypot(x, y)
    t = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1)
    n = normals.astype(np.float64)
    t -= np.sum(t * n, axis=-1, keepdims=True) * n
    return (t / np.linalg.norm(t, axis=-1, keepdims=True)).astype(np.float32)
