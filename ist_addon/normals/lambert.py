"""Lambertian least-squares photometric stereo (Woodham 1980): the baseline normals and
one of the starts of the Section 5 Ward fit.

Per texel, I = (rho_d / pi) max(n.wi, 0).  With g = (rho_d / pi) n the lit samples obey
I = g.wi, a 3x3 weighted least-squares problem per texel, solved for all texels at once.
Shadowed and specular samples violate the model; `trim_dark` and `trim_bright` drop
that fraction of each texel's darkest and brightest confident samples.
"""

import numpy as np


def _trim_weights(Y, w, trim_dark, trim_bright):
    """w with the darkest / brightest fractions of each row's confident samples zeroed."""
    valid = w > 0
    n_valid = valid.sum(axis=1)
    key = np.where(valid, Y, -np.inf)
    order = np.argsort(key, axis=1, kind="stable")
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(Y.shape[1])[None, :], axis=1)
    vrank = rank - (Y.shape[1] - n_valid)[:, None]        # rank among the valid ones
    lo = np.floor(trim_dark * n_valid)[:, None]
    hi = (n_valid - np.floor(trim_bright * n_valid))[:, None]
    keep = valid & (vrank >= lo) & (vrank < hi)
    return np.where(keep, w, 0.0)


def lambertian_normals(samples, trim_dark=0.0, trim_bright=0.0, min_samples=3):
    """(normal (N,3), rho_d (N,C), ok (N,) bool) by least squares on the gray signal.

    Texels with fewer than min_samples kept samples or a singular system get +z and
    ok False.  rho_d is then fitted per channel with the normal fixed.
    """
    Y, w = samples.gray()
    w = _trim_weights(Y, w, trim_dark, trim_bright)
    N = Y.shape[0]
    normal = np.zeros((N, 3))
    ok = np.zeros(N, dtype=bool)
    chunk = 8192
    for s in range(0, N, chunk):
        sl = slice(s, min(s + chunk, N))
        wi, _ = samples.directions(sl)
        ws, Ys = w[sl], Y[sl]
        if wi.ndim == 2:
            A = np.einsum("nm,mi,mj->nij", ws, wi, wi, optimize=True)
            b = np.einsum("nm,mi->ni", ws * Ys, wi, optimize=True)
        else:
            A = np.einsum("nm,nmi,nmj->nij", ws, wi, wi, optimize=True)
            b = np.einsum("nm,nmi->ni", ws * Ys, wi, optimize=True)
        tr = np.trace(A, axis1=1, axis2=2)
        good = ((ws > 0).sum(axis=1) >= min_samples) & (np.linalg.det(A) > 1e-9 * tr ** 3)
        g = np.zeros((A.shape[0], 3))
        if np.any(good):
            g[good] = np.linalg.solve(A[good], b[good][..., None])[..., 0]
        gn = np.linalg.norm(g, axis=1)
        good &= gn > 0
        normal[sl] = np.where(good[:, None], g / np.where(gn > 0, gn, 1)[:, None], [0.0, 0.0, 1.0])
        ok[sl] = good
    rho_d = lambert_albedo(samples, normal, w)
    return normal, rho_d, ok


def lambert_albedo(samples, normal, w=None):
    """rho_d (N,C) per channel by least squares with the normals fixed (gray weights w
    or the per-channel confidence)."""
    N, M, C = samples.I.shape
    rho = np.zeros((N, C))
    chunk = 8192
    for s in range(0, N, chunk):
        sl = slice(s, min(s + chunk, N))
        wi, _ = samples.directions(sl)
        if wi.ndim == 2:
            sh = np.maximum(normal[sl] @ wi.T, 0.0)
        else:
            sh = np.maximum(np.einsum("ni,nmi->nm", normal[sl], wi), 0.0)
        wc = samples.conf[sl].astype(np.float64)
        if w is not None:
            wc = wc * (w[sl] > 0)[..., None]
        num = np.einsum("nmc,nm,nmc->nc", wc, sh, samples.I[sl], optimize=True)
        den = np.einsum("nmc,nm->nc", wc, sh * sh, optimize=True)
        rho[sl] = np.pi * num / np.where(den > 0, den, 1.0)
    return np.maximum(rho, 0.0)
