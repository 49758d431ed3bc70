"""In-memory synthetic observations with known normals and tangents (Section 5 tests
and timings): an embossed height field, a rotating tangent field, Ward + Lambert
materials, distant lights and cameras.  Nothing is written to disk; the capture
generator for files on disk lives in ist_addon/synth.
"""

import numpy as np

from . import ward as W
from .samples import Samples


def embossed_normals(H, W_, depth=0.15, rng=None):
    """(H,W,3) unit normals of an embossed height field on the unit square: a raised
    disc with a soft rim, a ridge and a few smooth bumps (sample frame: x along
    columns, y up the rows, row 0 at the top)."""
    rng = np.random.default_rng(0) if rng is None else rng
    y, x = np.meshgrid(0.5 - (np.arange(H) + 0.5) / H, (np.arange(W_) + 0.5) / W_ - 0.5,
                       indexing="ij")
    r = np.hypot(x + 0.15, y - 0.1)
    h = depth * 0.5 * (1 + np.tanh((0.22 - r) / 0.04))                # embossed disc
    h += 0.6 * depth * np.exp(-((x - 0.25 - 0.2 * y) / 0.05) ** 2)    # ridge
    for _ in range(4):
        cx, cy = rng.uniform(-0.4, 0.4, 2)
        h += 0.5 * depth * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * 0.06 ** 2))
    dhdy, dhdx = np.gradient(h, -1.0 / H, 1.0 / W_)   # rows go down in y
    n = np.stack([-dhdx, -dhdy, np.ones_like(h)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def rotating_tangents(normals, turns=1.0):
    """(H,W,3) tangents whose azimuth turns about the image centre (circular brushing)
    plus `turns` extra half-turns across the width, projected onto each tangent plane."""
    H, W_ = normals.shape[:2]
    y, x = np.meshgrid(0.5 - (np.arange(H) + 0.5) / H, (np.arange(W_) + 0.5) / W_ - 0.5,
                       indexing="ij")
    a = np.arctan2(y, x) + np.pi / 2 + turns * np.pi * x
    u = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1)
    t = u - np.sum(u * normals, -1, keepdims=True) * normals
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


def gantry_directions(M, rng, spec_fraction=0.4, max_light=np.radians(75.0),
                      max_view=np.radians(60.0), spread=0.15):
    """(wi, wo) (M,3): cameras uniform over a cap, lights uniform over a cap or (for
    spec_fraction of them) near the mirror direction of the camera, as a gantry samples
    the specular peak densely."""
    def cap(n, mt):
        z = 1 - rng.random(n) * (1 - np.cos(mt))
        p = rng.random(n) * 2 * np.pi
        s = np.sqrt(1 - z * z)
        return np.stack([s * np.cos(p), s * np.sin(p), z], -1)

    wo = cap(M, max_view)
    wi = cap(M, max_light)
    k = int(round(spec_fraction * M))
    mirror = wo[:k] * [-1.0, -1.0, 1.0]
    jitter = rng.normal(0.0, spread, (k, 3))
    cand = mirror + jitter - np.sum(jitter * mirror, 1, keepdims=True) * mirror
    cand /= np.linalg.norm(cand, axis=1, keepdims=True)
    ok = cand[:, 2] > np.cos(max_light)
    wi[:k][ok] = cand[ok]
    return wi, wo


MATERIALS = {
    # rho_d (RGB), rho_s (RGB), alpha_x, alpha_y
    "paper": ([0.60, 0.30, 0.20], [0.25, 0.25, 0.25], 0.18, 0.18),
    "gloss": ([0.10, 0.30, 0.50], [0.45, 0.45, 0.45], 0.08, 0.08),
    "brushed": ([0.08, 0.08, 0.09], [0.60, 0.55, 0.50], 0.30, 0.08),
    "satin": ([0.30, 0.12, 0.12], [0.40, 0.40, 0.40], 0.25, 0.07),
}


def render(normals, tangents, material_map, materials, wi, wo, noise=0.0, rng=None,
           saturate=None):
    """Samples of I = f_r * max(n.wi, 0) for per-texel frames and a material index map.

    normals, tangents: (H,W,3); material_map: (H,W) int into `materials`, a list of
    (rho_d, rho_s, alpha_x, alpha_y).  noise: relative Gaussian noise (seeded rng).
    saturate: clip level; clipped samples get confidence 0.  Confidence is also 0 where
    the texel faces away from the light or the camera (attached shadow is kept as a
    valid zero only for the light).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    H, W_ = material_map.shape
    N = H * W_
    B = W.frames_from(normals.reshape(N, 3), tangents.reshape(N, 3))
    rd = np.array([m[0] for m in materials], dtype=np.float64)[material_map.reshape(N)]
    rs = np.array([m[1] for m in materials], dtype=np.float64)[material_map.reshape(N)]
    ax = np.array([m[2] for m in materials], dtype=np.float64)[material_map.reshape(N)]
    ay = np.array([m[3] for m in materials], dtype=np.float64)[material_map.reshape(N)]
    M = wi.shape[0]
    I = np.zeros((N, M, 3), dtype=np.float32)
    conf = np.zeros((N, M, 3), dtype=np.float32)
    step = 4096
    for s in range(0, N, step):
        sl = slice(s, min(s + step, N))
        wi_l, wo_l = W.local(B[sl], wi), W.local(B[sl], wo)
        f = W.ward_brdf(wi_l, wo_l, rd[sl, None], rs[sl, None], ax[sl, None],
                        ay[sl, None])
        val = f * np.maximum(wi_l[..., 2], 0.0)[..., None]
        if noise > 0:
            val = val * (1 + noise * rng.standard_normal(val.shape)) + \
                0.002 * noise * rng.standard_normal(val.shape)
        ok = (wo_l[..., 2] > 0)[..., None] & (wi[None, :, 2:3] > 0) & (wo[None, :, 2:3] > 0)
        ok = np.broadcast_to(ok, val.shape)
        if saturate is not None:
            ok = ok & (val < saturate)
        I[sl] = np.where(ok, val, 0.0)
        conf[sl] = ok
    cos_ref = np.broadcast_to(wi[:, 2].astype(np.float32), (N, M)).copy()
    return Samples(wi=wi.astype(np.float32), wo=wo.astype(np.float32), I=I, conf=conf,
                   index=np.arange(N), shape=(H, W_), cos_ref=cos_ref)
