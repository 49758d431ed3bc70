"""Tangents where the Ward fit sees no anisotropy, from the anisotropic texels around.

Section 5's Ward fit gives every texel a tangent, but where the lobe is round its
direction is arbitrary. A texel that is mostly wood and partly brushed metal still needs
the metal's tangent for the metal's share: on the anisotropic grid its samples land in
cells turned by its tangent, and an arbitrary one puts them where no other texel of the
metal has its samples (issue 15, section 1, aniso4: the pooled weights' separation 0.864
with the Ward tangents, 0.983 with these; 0.984 in the true frames). Tangents are axes
(t and -t are the same), so they are averaged as doubled angles about +z, weighted by
how anisotropic each texel is (anisotropy - ROUND, 0 below), with a Gaussian of SIGMA
texels; texels at least KEEP anisotropic keep their own, and every tangent is projected
back into its texel's plane.
"""

import numpy as np

SIGMA = 3.0       # texels
ROUND = 1.5       # Ward alpha ratio below which a lobe says nothing about its tangent
KEEP = 2.0        # ... and at or above which a texel keeps its own tangent


def fill_tangents(normals: np.ndarray, tangents: np.ndarray, index: np.ndarray,
                  anisotropy: np.ndarray) -> np.ndarray:
    """(H, W, 3) tangents: those of texels `index` (flat) whose Ward `anisotropy` is below
    KEEP replaced by the anisotropy-weighted doubled-angle mean of the texels around;
    unchanged where no anisotropic texel is near (or none at all)."""
    from scipy.ndimage import gaussian_filter
    H, W, _ = tangents.shape
    a = np.ones(H * W)
    a[index] = anisotropy
    w = np.clip(a - ROUND, 0.0, None)
    if not np.any(w > 0) or np.all(a[index] >= KEEP):
        return tangents
    T = tangents.reshape(-1, 3).astype(np.float64)
    th = np.arctan2(T[:, 1], T[:, 0])
    u = [gaussian_filter((w * f(2 * th)).reshape(H, W), SIGMA, mode="nearest").ravel()
         for f in (np.cos, np.sin)]
    strength = np.hypot(*u)
    fill = (a < KEEP) & (strength > 1e-6 * max(strength.max(), 1e-300))
    fill[np.setdiff1d(np.arange(H * W), index)] = False
    if not fill.any():
        return tangents
    t2 = 0.5 * np.arctan2(u[1], u[0])
    new = T.copy()
    new[fill] = np.stack([np.cos(t2[fill]), np.sin(t2[fill]), np.zeros(int(fill.sum()))], axis=1)
    N = normals.reshape(-1, 3).astype(np.float64)
    new[fill] -= (new[fill] * N[fill]).sum(axis=1, keepdims=True) * N[fill]
    norm = np.linalg.norm(new[fill], axis=1, keepdims=True)
    new[fill] = np.where(norm > 1e-6, new[fill] / np.maximum(norm, 1e-300), T[fill])
    return new.reshape(H, W, 3).astype(tangents.dtype)
