"""The observations of a texel that the Section 5 Ward fit uses: a fixed-size subset.

At paper scale (512 x 512 texels x 2,000 images) the full N x M x 3 stacks are 6 GB
and a Ward fit over every observation about 1.5 hours on two cores. The normal and
the lobe are decided by a few observations: those near the texel's mirror
configuration (the half vector h close to its normal, where the lobe is), plus a
spread of the others (the diffuse level, the lobe's tails, the zeros that bound its
width). Per texel the subset is, in order of priority:

* `spread`: images chosen once for the capture by farthest-point selection in
  (wi, wo) at the sample centre (the same images for every texel);
* `mirror`: the confident, non-grazing images whose h is nearest the texel's
  Lambertian normal (photometric stereo on the diffuse part, lambert.py);
* `bright`: the images that exceed the Lambertian prediction most (the highlight,
  where the Lambertian normal is off);

then the next-nearest to the mirror configuration fill the slots the sets share.
The choice depends on the texel's own observations only (never on its block).
"""

import numpy as np

from . import ward as W

CHUNK = 2048        # texels a pass of select


def spread_images(wi, wo, n):
    """n image indices spread over the (wi, wo) (M,3) directions by deterministic
    farthest-point selection, starting from the image nearest normal incidence."""
    f = np.concatenate([np.asarray(wi, np.float64), np.asarray(wo, np.float64)], axis=1)
    M = len(f)
    n = min(int(n), M)
    chosen = [int(np.argmax(f[:, 2] + f[:, 5]))]
    d = np.sum((f - f[chosen[0]]) ** 2, axis=1)
    while len(chosen) < n:
        j = int(np.argmax(d))
        if d[j] <= 0:
            break
        chosen.append(j)
        d = np.minimum(d, np.sum((f - f[j]) ** 2, axis=1))
    return np.array(sorted(chosen), dtype=np.int64)


def _top(score, k):
    """(n, k) column indices of the k largest entries of each row of score (n, M)."""
    k = min(k, score.shape[1])
    return np.argpartition(-score, k - 1, axis=1)[:, :k] if k > 0 else np.zeros((len(score), 0), int)


def select(Y, w, wi, wo, n_lambert, kd, spread, n_mirror=32, n_bright=8, max_angle=None):
    """(n, K) sorted image indices per texel, K = len(spread) + n_mirror + n_bright
    (at most M): see the module doc.  Y, w (n,M) gray signal and confidence; wi, wo
    (M,3) or (n,M,3); n_lambert (n,3), kd (n,) its Lambertian normal and k_d;
    max_angle: images whose light or view is farther from n_lambert are not mirror or
    bright candidates (the fit ignores them, fit._not_grazing)."""
    n, M = Y.shape
    if n > CHUNK:                                       # bounded temporaries
        pick = (lambda a, sl: a if a.ndim == 2 else a[sl])
        return np.concatenate([select(Y[s:s + CHUNK], w[s:s + CHUNK], pick(wi, slice(s, s + CHUNK)),
                                      pick(wo, slice(s, s + CHUNK)), n_lambert[s:s + CHUNK],
                                      kd[s:s + CHUNK], spread, n_mirror, n_bright, max_angle)
                               for s in range(0, n, CHUNK)])
    K = min(M, len(spread) + n_mirror + n_bright)
    h = W.half_vectors(wi, wo)
    if wi.ndim == 2:
        cos_h, ci, co = n_lambert @ h.T, n_lambert @ np.asarray(wi, np.float64).T, \
            n_lambert @ np.asarray(wo, np.float64).T
    else:
        cos_h = np.einsum("ni,nmi->nm", n_lambert, h)
        ci = np.einsum("ni,nmi->nm", n_lambert, wi)
        co = np.einsum("ni,nmi->nm", n_lambert, wo)
    ok = w > 0
    if max_angle is not None:
        c = np.cos(max_angle)
        ok &= (ci > c) & (co > c)
    score = np.where(ok, cos_h, -2.0)                   # in [-1, 1]; -2: not a candidate
    excess = np.where(ok, Y - kd[:, None] * np.maximum(ci, 0.0), -np.inf)
    rows = np.arange(n)[:, None]
    prio = score.copy()                                 # the fill: nearest mirror first
    for bonus, top in ((10.0, _top(score, n_mirror)), (20.0, _top(excess, n_bright))):
        mark = np.zeros((n, M), dtype=bool)
        mark[rows, top] = True
        prio += bonus * (mark & ok)
    prio[:, spread] += 40.0
    idx = _top(prio, K)
    return np.sort(idx, axis=1)
