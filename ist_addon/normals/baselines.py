"""The Ward baselines of Figures 16-17 (Section 7 comparisons): an independent Ward
fit at every texel, and Ward fits clustered with k-means (Lensch et al. 2003 style),
both scored by the RMS error of the reflectance they reproduce.

RMS is over every confident sample and channel of f_r = I / cos_ref (the reflectance
samples of geometry.observe, whose cosine is taken from the capture's +z or given
normals); without cos_ref it is over I = pixel / E.  Each texel keeps its own frame
(normal and tangent from the Section 5 fit) in both baselines; clustering shares the
BRDF parameters only.
"""

from dataclasses import dataclass

import numpy as np

from .fit import colour_equations, fit_ward, lobe_bases, nnls2


def model_radiance(samples, sl, frames, rho_d, rho_s, alpha_x, alpha_y):
    """I (n,M,C) of Ward + Lambert with per-texel frames and parameters (texels `sl`)."""
    theta = np.stack([np.zeros(len(frames)), np.zeros(len(frames)), np.log(alpha_x),
                      np.log(alpha_y)], axis=1)
    diff, spec = lobe_bases(samples, sl, frames, theta)
    return (diff[..., None] * (np.asarray(rho_d)[:, None, :] / np.pi)
            + spec[..., None] * np.asarray(rho_s)[:, None, :])


def _sse(samples, sl, I_model):
    I = samples.I[sl].astype(np.float64)
    wc = samples.conf[sl].astype(np.float64)
    r = I_model - I
    if samples.cos_ref is not None:
        c = samples.cos_ref[sl].astype(np.float64)[..., None]
        r = np.where(wc > 0, r / np.where(c > 0, c, 1.0), 0.0)
    return np.einsum("nmc,nmc,nmc->n", wc, r, r), wc.sum(axis=(1, 2))


def rms_of(samples, frames, rho_d, rho_s, alpha_x, alpha_y, chunk=2048):
    """(overall RMS, per-texel RMS (N,)) of the reflectance reproduced by the given
    per-texel Ward + Lambert parameters."""
    N = samples.n_texels
    sse, cnt = np.zeros(N), np.zeros(N)
    for s in range(0, N, chunk):
        sl = slice(s, min(s + chunk, N))
        I_model = model_radiance(samples, sl, frames[sl], rho_d[sl], rho_s[sl],
                                 alpha_x[sl], alpha_y[sl])
        sse[sl], cnt[sl] = _sse(samples, sl, I_model)
    overall = float(np.sqrt(sse.sum() / max(cnt.sum(), 1.0)))
    return overall, np.sqrt(sse / np.maximum(cnt, 1.0))


def ward_rms_per_texel(samples, fit=None, **fit_kwargs):
    """Figure 16 "Ward (unclustered)": (RMS, WardFit) of an independent Ward fit per
    texel (fit_ward with fit_kwargs unless `fit` is given)."""
    if fit is None:
        fit = fit_ward(samples, **fit_kwargs)
    rms, _ = rms_of(samples, fit.frames, fit.rho_d, fit.rho_s, fit.alpha_x, fit.alpha_y)
    return rms, fit


def kmeans(X, k, rng, iterations=100, n_init=5):
    """(labels (N,), centres (k,D)): Lloyd's k-means with k-means++ seeding from the
    numpy Generator `rng` (deterministic for a given seed); the best of n_init runs
    (lowest within-cluster sum of squares)."""
    best = None
    for _ in range(n_init):
        labels, centres = _kmeans_once(X, k, rng, iterations)
        sse = float(np.sum((np.asarray(X) - centres[labels]) ** 2))
        if best is None or sse < best[0]:
            best = (sse, labels, centres)
    return best[1], best[2]


def _kmeans_once(X, k, rng, iterations):
    X = np.asarray(X, dtype=np.float64)
    N = X.shape[0]
    k = int(min(k, N))
    centres = np.empty((k, X.shape[1]))
    centres[0] = X[rng.integers(N)]
    d2 = np.sum((X - centres[0]) ** 2, axis=1)
    for j in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else np.full(N, 1.0 / N)
        centres[j] = X[rng.choice(N, p=p)]
        d2 = np.minimum(d2, np.sum((X - centres[j]) ** 2, axis=1))
    labels = np.full(N, -1)
    for _ in range(iterations):
        dist = (np.sum(X * X, 1)[:, None] - 2 * X @ centres.T + np.sum(centres ** 2, 1)[None, :])
        new = np.argmin(dist, axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            members = labels == j
            if np.any(members):
                centres[j] = X[members].mean(axis=0)
            else:                                   # re-seed an empty cluster
                centres[j] = X[np.argmax(np.min(dist, axis=1))]
    return labels, centres


def ward_features(fit):
    """Standardized Ward parameter vectors for clustering: rho_d and rho_s (per
    channel), log alpha_x, log alpha_y (Section 7, "k-means on Ward parameters").
    Frames are not clustered."""
    f = np.concatenate([fit.rho_d, fit.rho_s, np.log(fit.alpha_x)[:, None],
                        np.log(fit.alpha_y)[:, None]], axis=1)
    sd = f.std(axis=0)
    return (f - f.mean(axis=0)) / np.where(sd > 0, sd, 1.0)


@dataclass
class ClusteredWard:
    labels: np.ndarray      # (N,) cluster of each texel
    rho_d: np.ndarray       # (k,C)
    rho_s: np.ndarray       # (k,C)
    alpha_x: np.ndarray     # (k,)
    alpha_y: np.ndarray     # (k,)
    rms: float


def ward_rms_kmeans(samples, fit, k, rng, chunk=2048):
    """Figure 16 "Ward + k-means": cluster the per-texel Ward fits into k materials and
    score the SVBRDF where every texel uses its cluster's BRDF (its own frame).

    Each cluster's lobe widths are the geometric mean over its texels; its rho_d, rho_s
    (per channel) are then re-fitted to all of its texels' samples at once (pooled 2x2
    non-negative least squares).  Returns a `ClusteredWard`.
    """
    labels, _ = kmeans(ward_features(fit), k, rng)
    k = int(labels.max()) + 1
    counts = np.maximum(np.bincount(labels, minlength=k), 1)
    ax = np.exp(np.bincount(labels, np.log(fit.alpha_x), minlength=k) / counts)
    ay = np.exp(np.bincount(labels, np.log(fit.alpha_y), minlength=k) / counts)
    N, C = samples.n_texels, samples.I.shape[2]
    sums = np.zeros((5, k, C))
    for s in range(0, N, chunk):
        sl = slice(s, min(s + chunk, N))
        lab = labels[sl]
        theta = np.stack([np.zeros(len(lab)), np.zeros(len(lab)), np.log(ax[lab]),
                          np.log(ay[lab])], axis=1)
        eqs = colour_equations(samples, sl, fit.frames[sl], theta)
        for q, e in enumerate(eqs):
            np.add.at(sums[q], lab, e)
    kd, ks = nnls2(*sums)
    rho_d, rho_s = np.pi * kd, ks
    rms, _ = rms_of(samples, fit.frames, rho_d[labels], rho_s[labels], ax[labels], ay[labels],
                    chunk)
    return ClusteredWard(labels=labels, rho_d=rho_d, rho_s=rho_s, alpha_x=ax, alpha_y=ay,
                         rms=rms)
