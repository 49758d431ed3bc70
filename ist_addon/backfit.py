"""The 1D level of one basis refitted as a whole against its table (Section 4.3.2).

The paper's split is top-down: the tabular basis becomes the 2D terms
rho ~ g_0(theta_d, phi_d) + f_1(theta_h) g_1(theta_d, phi_d) (levels.brdf_terms), and
each g_l then becomes 1D curves a_l(theta_d) + b_l(theta_d) r_l(phi_d) (levels.curves_d).
Each step fits the previous step's output, so f_1 is chosen for the 2D maps. On a flat
sample every texel sees the same few hundred direction pairs, about one per cell of
the 30 x 15 (theta_d, phi_d) grid: a g_1 cell is then set by one sample at whatever
theta_h it lies, and f_1 takes the shape that suits those cells (the round trip's
brass lobe came out a third too wide at 4 degrees from the peak). The 1D curves have
far fewer unknowns, so on the whole table they determine f_1 well.

`backfit` starts from the sequential result and minimises, over f_1 and the theta_d
curves of both terms at once,

    sum C^2 (rho - sum_l f_l(theta_h) [a_l(theta_d) + b_l(theta_d) r_l(phi_d)])^2

on the table's cells with weight (C: the 2D fit's weights), f_0 = 1 (the diffuse term's
value constraint), f_1 non-increasing (monotone), all >= 0, by alternating exact
non-negative least squares, so the objective never increases:

- f_1: one unknown per theta_h row, a separable quadratic; the monotone constraint is
  its weighted isotonic regression (scipy), exact for such a quadratic.
- a_l, b_l: per (theta_d, channel), up to 4 unknowns (nnqp where the plain solve is not
  >= 0). A faded term (levels.fade_d, the form cross-validation chose) keeps its form:
  a_l = s cos^2, b_l = s sin^2 r-scale, one unknown s.

The phi_d curves r_l stay as the split fitted them to the filled 2D maps. Refitting them
too lowered the table error further but let a term's few grazing cells shape its phi_d
curve: on tools/roundtrip.py seed 3 it took the 1D held-out figure from 0.095 to 0.279
(one shot at 1.09), on the 72-shot round trip from 0.449 to 0.622. Then the theta_d
rows that the data barely determine follow their neighbours (levels.fill_curves, with a
lower threshold than after the split: levels.FILL_FULL_BACKFIT).

Measured (1D held-out relative RMS, sequential -> backfit): tools/roundtrip.py at 288
shots, seeds 0-4, 0.163 / 0.123 / 0.081 / 0.176 / 0.092 -> 0.057 / 0.098 / 0.048 /
0.100 / 0.088, worst shot 0.57 -> 0.47; at 144 shots 0.166 -> 0.095, at 72 shots 0.528 ->
0.449 (both with the split's fill threshold); tests/test_heldout.py's 50-image capture
0.229 -> 0.160 (the oracle 0.570); the DiLiGenT ball 0.093 -> 0.0895.
"""

from typing import NamedTuple

import numpy as np
from scipy.optimize import isotonic_regression

from .factor import nnqp
from .factor.nnqp import ridge

BACKFIT = dict(tol=1e-5, max_iter=100)   # stop: relative fall of the objective below tol


class Curves(NamedTuple):
    """One term's 1D curves a(theta_d) + b(theta_d) r(phi_d), r scaled to max 1 (as
    levels.curves_d returns them); faded: a = s cos^2 theta_d, b = s sin^2 theta_d max(r')
    for the unscaled r' (levels.fade_d)."""
    a: np.ndarray        # (n_d, 3)
    b: np.ndarray        # (n_d, 3)
    r: np.ndarray        # (n_p,)
    faded: bool


class Table(NamedTuple):
    """The live entries of a basis table: cell indices, squared weight, value."""
    h: np.ndarray
    dc: np.ndarray       # theta_d row * 3 + channel
    d: np.ndarray
    p: np.ndarray
    w: np.ndarray
    y: np.ndarray
    n_h: int
    n_d: int
    n_p: int


def table(R: np.ndarray, C2: np.ndarray) -> Table:
    """R, C2 (n_h, n_d, n_p, 3) -> the entries with weight."""
    n_h, n_d, n_p, _ = R.shape
    h, d, p, c = np.nonzero(C2 > 0)
    return Table(h, d * 3 + c, d, p, C2[h, d, p, c].astype(np.float64),
                 R[h, d, p, c].astype(np.float64), n_h, n_d, n_p)


def _sum(key, v, n):
    return np.bincount(key, weights=v, minlength=n)


def _nnls_rows(G, B):
    """min 1/2 x^T G x - b^T x, x >= 0, per row: the plain solve where it is already >= 0
    (then it is the optimum), nnqp's exact enumeration where it is not."""
    # nnqp's relative ridge: a faded term's all-0 column gets 0, and two columns that
    # coincide (a flat r_l) split their share.
    G = ridge(G)
    X = np.linalg.solve(G, B[..., None])[..., 0]
    bad = ~np.all(X >= 0, axis=-1) | ~np.all(np.isfinite(X), axis=-1)
    if np.any(bad):
        X[bad] = nnqp(G[bad], B[bad])[0]
    return X


def _pred(t: Table, f1, terms):
    c0, c1 = terms
    g0 = c0.a.ravel()[t.dc] + c0.b.ravel()[t.dc] * c0.r[t.p]
    g1 = c1.a.ravel()[t.dc] + c1.b.ravel()[t.dc] * c1.r[t.p]
    return g0, g1


def objective(t: Table, f1, terms) -> float:
    """The weighted squared error of the 1D level on the table's entries."""
    g0, g1 = _pred(t, f1, terms)
    return float(np.sum(t.w * (t.y - g0 - f1[t.h] * g1) ** 2))


def _unfade(c: Curves, cos2, sin2) -> Curves:
    """A faded term with r unscaled, so that b = a tan^2 theta_d on every row and the
    (a, b) step can keep that ratio with one unknown s per row."""
    if not c.faded:
        return c
    num, den = float(np.sum(c.b * cos2[:, None])), float(np.sum(c.a * sin2[:, None]))
    top = num / den if den > 0 and num > 0 else 1.0
    return Curves(c.a, c.a / cos2[:, None] * sin2[:, None], c.r * top, True)


def _rescale(c: Curves) -> Curves:
    """r to max 1, b carrying the scale (a faded term's b becomes s sin^2 max r)."""
    top = c.r.max()
    return c if top <= 0 else c._replace(b=c.b * top, r=c.r / top)


def _f_step(t: Table, f1, terms):
    g0, g1 = _pred(t, f1, terms)
    wh = _sum(t.h, t.w * g1 * g1, t.n_h)
    num = _sum(t.h, t.w * (t.y - g0) * g1, t.n_h)
    live = wh > 0
    fh = np.where(live, num / np.where(live, wh, 1.0), f1)
    # rows without weight keep their place in the order at a negligible weight
    tiny = 1e-12 * max(float(wh.max()), 1e-300)
    f = np.maximum(isotonic_regression(fh, weights=np.where(live, wh, tiny), increasing=False).x, 0.0)
    top = f.max()
    if top <= 0:
        return f1, terms
    c1 = terms[1]
    return f / top, [terms[0], c1._replace(a=c1.a * top, b=c1.b * top)]


def _ab_step(t: Table, f1, terms, cos2, sin2):
    """Per (theta_d, channel) the 4 unknowns (a_0, b_0, a_1, b_1); a faded term has one
    (s, times cos^2 + sin^2 r) and its second column is 0."""
    f = (np.ones(len(t.h)), f1[t.h])
    cols = []
    for l, c in enumerate(terms):
        if c.faded:
            cols += [f[l] * (cos2[t.d] + sin2[t.d] * c.r[t.p]), np.zeros(len(t.h))]
        else:
            cols += [f[l], f[l] * c.r[t.p]]
    X = np.stack(cols, -1)
    n = t.n_d * 3
    G = np.zeros((n, 4, 4))
    for i in range(4):
        for j in range(i, 4):
            G[:, i, j] = G[:, j, i] = _sum(t.dc, t.w * X[:, i] * X[:, j], n)
    B = np.stack([_sum(t.dc, t.w * t.y * X[:, i], n) for i in range(4)], -1)
    sol = _nnls_rows(G, B).reshape(t.n_d, 3, 4)
    out = []
    for l, c in enumerate(terms):
        u, v = sol[..., 2 * l], sol[..., 2 * l + 1]
        out.append(c._replace(a=u * cos2[:, None], b=u * sin2[:, None]) if c.faded
                   else c._replace(a=u, b=v))
    return out


def backfit(R: np.ndarray, C2: np.ndarray, f1: np.ndarray, terms: list, td: np.ndarray,
            tol: float = BACKFIT["tol"], max_iter: int = BACKFIT["max_iter"]) -> tuple:
    """(f1, [Curves diffuse, Curves specular], n_iter) from the sequential fit (module
    docstring). R: the basis table (n_h, n_d, n_p, 3); C2: its squared weights, as the 2D
    fit used them; td: the theta_d cell centres. The phi_d curves r_l stay as the split
    gave them."""
    t = table(np.asarray(R, np.float64), np.asarray(C2, np.float64))
    f1 = np.asarray(f1, np.float64)
    terms = [Curves(*(np.asarray(x, np.float64) for x in c[:3]), bool(c[3])) for c in terms]
    if len(t.h) == 0:
        return f1, terms, 0
    cos2, sin2 = np.cos(td) ** 2, np.sin(td) ** 2
    terms = [_unfade(c, cos2, sin2) for c in terms]
    prev = objective(t, f1, terms)
    it = 0
    for it in range(1, max_iter + 1):
        f1, terms = _f_step(t, f1, terms)
        terms = _ab_step(t, f1, terms, cos2, sin2)
        obj = objective(t, f1, terms)
        if prev - obj <= tol * max(obj, 1e-300):
            break
        prev = obj
    return f1, [_rescale(c) for c in terms], it
