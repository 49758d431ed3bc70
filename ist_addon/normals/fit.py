"""Initial normal and tangent per texel: a batched Levenberg-Marquardt fit of the
Ward + Lambert BRDF with the frame's rotation angles free (Section 5, first stage).

Method (all texels of a chunk iterate together; no per-texel Python loop):

* Unknowns per texel: the frame B (normal n, tangent t), updated by three rotation
  angles about its own axes (two tilt the normal, psi turns the tangent about it;
  ward.py), and log k_d, log k_s, log alpha_x, log alpha_y.  The frame is re-based
  after every accepted step, so the angles are always small and never singular.
* Residual: sqrt(w) (I_model - Y) on the gray signal Y = channel mean of pixel / E;
  w is the confidence (0 = ignored; a sample with any saturated channel is dropped),
  also 0 for grazing samples (light or view beyond `max_angle` from the Lambertian
  normal), which a Ward lobe explains worst.
* Solver: per texel the 7x7 normal equations (J^T W J + lam diag(J^T W J)) d = -J^T W r
  are solved as one batch with np.linalg.solve on (n,7,7); each texel accepts or
  rejects its step and adapts its own lam.  Converged texels leave the active set.
* Starts: normals from Lambertian photometric stereo (trimmed least squares) and from
  the half vectors of the brightest samples, each with an anisotropic lobe, a few LM
  iterations each; from the better, the tangent angle psi is searched over [0, pi)
  by cost alone (with that lobe and with an anisotropic one); the best continues to
  convergence.  Texels whose residual then stands out from their chunk (a local
  minimum) retry every normal start x three tangent angles with LM, keeping the best.
* Colour: with the frame and lobe widths fixed, rho_d and rho_s per channel are a 2x2
  non-negative least-squares problem per texel (closed form).
"""

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ..threads import map_chunks
from . import ward as W
from .lambert import lambertian_normals
from .samples import unflatten

LOG_BOUNDS = np.array([[-25.0, 5.0],                       # log k_d
                       [-25.0, 6.0],                       # log k_s
                       [np.log(W.ALPHA_MIN), np.log(W.ALPHA_MAX)],
                       [np.log(W.ALPHA_MIN), np.log(W.ALPHA_MAX)]])
MAX_ANGLE_STEP = 0.35     # radians per LM step
MAX_LOG_STEP = 2.0
RETRY_FACTOR = 3.0        # retry texels whose RMS exceeds this times the chunk median ...
RETRY_FRACTION = 0.05     # ... and is among this top fraction of the chunk
RETRY_START = 99          # WardFit.start of a texel won by the retry
LOBE_WIDEN, LOBE_EPS = 2.0, 1e-3   # lobe_reach: the lobe twice as wide, above 1e-3 of diffuse
LOBE_MIN_COS = 0.2                 # ... and lights within ~78 degrees of the normal's horizon
POLISH_ELEMENTS = 65536            # texels x observations of one polish LM (a few MB: in cache)


@dataclass
class WardFit:
    """Per-texel result of `fit_ward` (N texels of the Samples it was fitted to)."""

    frames: np.ndarray      # (N,3,3) columns t, b, n
    rho_d: np.ndarray       # (N,C) diffuse albedo (k_d = rho_d / pi)
    rho_s: np.ndarray       # (N,C) specular albedo of the Ward lobe
    alpha_x: np.ndarray     # (N,) lobe width along the tangent
    alpha_y: np.ndarray     # (N,) lobe width along the bitangent
    rms: np.ndarray         # (N,) RMS gray radiance residual over the confident samples
    iterations: np.ndarray  # (N,) LM iterations used in the final run
    converged: np.ndarray   # (N,) bool
    start: np.ndarray       # (N,) index of the start that won
    index: np.ndarray       # (N,) flat texel indices
    shape: tuple            # (H, W)

    @property
    def normal(self):
        return self.frames[..., 2]

    @property
    def tangent(self):
        return self.frames[..., 0]

    @property
    def angles(self):
        """(theta_n, phi_n, psi) (N,) each, radians: the normal's polar and azimuth angle
        relative to +z and the tangent's angle about it (ward.frame_angles)."""
        return W.frame_angles(self.frames)

    @property
    def anisotropy(self):
        """max(alpha_x, alpha_y) / min(alpha_x, alpha_y) >= 1."""
        return np.maximum(self.alpha_x, self.alpha_y) / np.minimum(self.alpha_x, self.alpha_y)

    def features(self):
        """(N, C + 3) float32 log parameters that do not depend on the frame: log rho_d
        per channel, log of the mean rho_s, log of the wider and of the narrower alpha
        (the pooled weights' start, pooled.ward_start)."""
        a, b = np.maximum(self.alpha_x, self.alpha_y), np.minimum(self.alpha_x, self.alpha_y)
        return np.column_stack([np.log(np.maximum(self.rho_d, 0) + 1e-3),
                                np.log(np.maximum(self.rho_s, 0).mean(axis=1) + 1e-4),
                                np.log(a), np.log(b)]).astype(np.float32)

    def maps(self):
        """(normal map, tangent map) as (H,W,3) float32 images (zero outside the texels)."""
        where = SimpleNamespace(index=self.index, shape=self.shape)
        return (unflatten(self.normal.astype(np.float32), where),
                unflatten(self.tangent.astype(np.float32), where))


# ---------------------------------------------------------------- LM core

def _evaluate(B, theta, wi, wo, h, jacobian):
    wi_l, wo_l, h_l = W.local(B, wi), W.local(B, wo), W.local(B, h)
    return W.ward_radiance(wi_l, wo_l, h_l, theta, jacobian=jacobian)


def _cost(I, Y, w):
    r = I - Y
    return np.einsum("nm,nm->n", w * r, r, dtype=np.float64), r


def _take(x, idx):
    return x if x.ndim == 2 else x[idx]


def lm_ward(B, theta, wi, wo, Y, w, iterations=30, tol=1e-6, lam0=1e-2, dtype=np.float32,
            diffuse=None):
    """Batched Levenberg-Marquardt on n texels (Section 5 fit).  B (n,3,3) frames and
    theta (n,4) log-parameters are updated in copies and returned with
    (cost (n,), iterations (n,), converged (n,)).

    wi, wo: (M,3) shared or (n,M,3); Y, w: (n,M) gray radiance and confidence.  Model
    and Jacobian are evaluated in `dtype`; the 7x7 systems and costs in float64.
    diffuse: optional `DiffuseMoments` of further observations that the lobe does not
    reach: their cost (I = k_d n.wi there) is added in closed form (polish_ward).
    A texel stops when an accepted step lowers its cost by less than `tol` (relative),
    or a step is below 1e-6 (radians / log units), or its damping saturates.
    """
    B, theta = np.array(B, dtype=np.float64), np.array(theta, dtype=np.float64)
    h = W.half_vectors(wi, wo).astype(dtype)
    wi, wo = np.asarray(wi, dtype=dtype), np.asarray(wo, dtype=dtype)
    Y, w = np.asarray(Y, dtype=dtype), np.asarray(w, dtype=dtype)
    n = B.shape[0]
    I, Ja = _evaluate(B, theta, wi, wo, h, True)
    cost, ra = _cost(I, Y, w)
    Ad = gd = None
    if diffuse is not None:
        cd, Ad, gd = diffuse.terms(B, theta)
        cost = cost + cd
    lam = np.full(n, lam0)
    iters = np.zeros(n, dtype=np.int32)
    done = np.zeros(n, dtype=bool)
    act = np.arange(n)
    eye = np.eye(W.N_PARAMS)
    for _ in range(iterations):
        if act.size == 0:
            break
        wa = w[act]
        Jw = Ja * wa[:, None, :]                        # J is (n, 7, M)
        A = np.matmul(Jw, Ja.transpose(0, 2, 1)).astype(np.float64)
        g = np.matmul(Jw, ra[..., None])[..., 0].astype(np.float64)
        del Jw
        if Ad is not None:
            A, g = A + Ad, g + gd
        d = np.einsum("npp->np", A)
        d = np.maximum(d, 1e-9 * d.max(axis=1, keepdims=True) + 1e-30)
        A_l = A + (lam[act][:, None] * d)[:, :, None] * eye
        step = -np.linalg.solve(A_l, g[..., None])[..., 0]
        step[:, :3] = np.clip(step[:, :3], -MAX_ANGLE_STEP, MAX_ANGLE_STEP)
        step[:, 3:] = np.clip(step[:, 3:], -MAX_LOG_STEP, MAX_LOG_STEP)
        B_new = W.rotate_frames(B[act], step[:, :3])
        th_new = np.clip(theta[act] + step[:, 3:], LOG_BOUNDS[:, 0], LOG_BOUNDS[:, 1])
        I_new, J_new = _evaluate(B_new, th_new, _take(wi, act), _take(wo, act),
                                 _take(h, act), True)
        c_new, r_new = _cost(I_new, Y[act], wa)
        if Ad is not None:
            cd_new, Ad_new, gd_new = diffuse.take(act).terms(B_new, th_new)
            c_new = c_new + cd_new
        c_old = cost[act]
        acc = c_new < c_old
        iters[act] += 1
        ia = act[acc]
        B[ia], theta[ia], cost[ia] = B_new[acc], th_new[acc], c_new[acc]
        lam[act] = np.where(acc, np.maximum(lam[act] * 0.3, 1e-7), np.minimum(lam[act] * 4.0, 1e8))
        Ja[acc], ra[acc] = J_new[acc], r_new[acc]
        if Ad is not None:
            Ad[acc], gd[acc] = Ad_new[acc], gd_new[acc]
        rel = (c_old - np.minimum(c_new, c_old)) / np.maximum(c_old, 1e-30)
        tiny = np.abs(step).max(axis=1) < 1e-6          # radians / log units
        small = (acc & (rel < tol)) | tiny | (lam[act] >= 1e8) | (c_old <= 1e-30)
        done[act[small]] = True
        keep = ~small
        if not np.all(keep):
            act, Ja, ra = act[keep], Ja[keep], ra[keep]
            if Ad is not None:
                Ad, gd = Ad[keep], gd[keep]
    return B, theta, cost, iters, done


@dataclass
class DiffuseMoments:
    """Second moments of a texel's observations where only the Lambertian term of the
    Section 5 model is alive (the lobe is negligible there), in world coordinates:
    M2 = sum w wi wi^T (n,3,3), m1 = sum w Y wi (n,3), m0 = sum w Y^2 (n,).  With
    g = k_d n the model is I = g.wi, so their cost is g^T M2 g - 2 g.m1 + m0 for any
    frame, without touching the observations again."""

    M2: np.ndarray
    m1: np.ndarray
    m0: np.ndarray

    @classmethod
    def of(cls, wi, Y, w):
        """From directions wi (n,M,3), gray radiance Y and weights w (n,M)."""
        wi = np.asarray(wi, dtype=np.float64)
        ww = np.asarray(w, dtype=np.float64)
        Yw = ww * Y
        M2 = np.matmul((wi * ww[..., None]).transpose(0, 2, 1), wi)
        return cls(M2, np.einsum("nm,nmi->ni", Yw, wi), np.einsum("nm,nm->n", Yw, Y))

    def take(self, idx):
        return DiffuseMoments(self.M2[idx], self.m1[idx], self.m0[idx])

    def terms(self, B, theta):
        """(cost (n,), Gauss-Newton matrix (n,7,7), gradient (n,7)) at frames B and
        log-parameters theta, in lm_ward's parameter order: the normal moves as
        n + d_y t - d_x b (ward.py), and dg/dlog k_d = g."""
        kd = np.exp(theta[:, W.P_KD])[:, None]
        t, b, n = B[..., 0], B[..., 1], B[..., 2]
        g = kd * n
        M2g = np.einsum("nij,nj->ni", self.M2, g)
        cost = np.einsum("ni,ni->n", g, M2g - 2 * self.m1) + self.m0
        G = np.zeros((len(B), 3, W.N_PARAMS))
        G[:, :, 0], G[:, :, 1], G[:, :, 3 + W.P_KD] = -kd * b, kd * t, g
        A = np.matmul(G.transpose(0, 2, 1), np.matmul(self.M2, G))
        grad = np.einsum("nip,ni->np", G, M2g - self.m1)
        return np.maximum(cost, 0.0), A, grad


# ---------------------------------------------------------------- starts

def highlight_normals(wi, wo, Y, w, n_lambert, kd, top=3):
    """Normals from the half vectors of the `top` samples that exceed the Lambertian
    prediction most (the brightest-highlight half vector), weighted by the excess."""
    h = W.half_vectors(wi, wo)
    if wi.ndim == 2:
        shade = np.maximum(n_lambert @ wi.T, 0.0)
    else:
        shade = np.maximum(np.einsum("ni,nmi->nm", n_lambert, wi), 0.0)
    excess = np.where(w > 0, Y - kd[:, None] * shade, -np.inf)
    idx = np.argsort(-excess, axis=1)[:, :top]
    ex = np.take_along_axis(excess, idx, axis=1)
    ex = np.where(np.isfinite(ex), np.maximum(ex, 0.0), 0.0) + 1e-12
    hs = h[idx] if h.ndim == 2 else np.take_along_axis(h, idx[..., None], axis=1)
    nh = np.einsum("nk,nki->ni", ex, hs)
    nn = np.linalg.norm(nh, axis=1, keepdims=True)
    return np.where(nn > 0, nh / np.where(nn > 0, nn, 1), n_lambert)


def _initial_shape(B, wi, wo, Y, w, kd, ax, ay):
    """theta (n,4) for a start: k_d from Lambert, k_s matching the largest excess."""
    n = B[..., 2]
    if wi.ndim == 2:
        ci, co = n @ wi.T, n @ wo.T
    else:
        ci, co = np.einsum("ni,nmi->nm", n, wi), np.einsum("ni,nmi->nm", n, wo)
    excess = np.where((w > 0) & (ci > 0.05), Y - kd[:, None] * np.maximum(ci, 0), -np.inf)
    j = np.argmax(excess, axis=1)
    ex = np.maximum(np.take_along_axis(excess, j[:, None], 1)[:, 0], 0.0)
    ci_j = np.maximum(np.take_along_axis(ci, j[:, None], 1)[:, 0], 0.05)
    co_j = np.maximum(np.take_along_axis(co, j[:, None], 1)[:, 0], W.COS_O_FLOOR)
    ks = ex * 4 * np.pi * ax * ay * np.sqrt(co_j / ci_j)
    theta = np.stack([np.log(np.maximum(kd, 1e-6)), np.log(np.maximum(ks, 1e-6)),
                      np.full(len(kd), np.log(ax)), np.full(len(kd), np.log(ay))], axis=1)
    return np.clip(theta, LOG_BOUNDS[:, 0], LOG_BOUNDS[:, 1])


def _rotate_about_normal(B, psi):
    c, s = np.cos(psi), np.sin(psi)
    t = c * B[..., 0] + s * B[..., 1]
    return np.stack([t, np.cross(B[..., 2], t), B[..., 2]], axis=-1)


# ---------------------------------------------------------------- colour

def lobe_bases(samples, sl, B, theta):
    """(diffuse, specular) bases (n,M): I = k_d * diffuse + k_s * specular for the
    frames B and lobe widths in theta (its k_d, k_s entries are ignored)."""
    wi, wo = samples.directions(sl)
    h = W.half_vectors(wi, wo)
    th = np.array(theta, dtype=np.float64)
    th[:, W.P_KD] = -np.inf          # k_d = 0
    th[:, W.P_KS] = 0.0              # k_s = 1
    wi_l, wo_l, h_l = W.local(B, wi), W.local(B, wo), W.local(B, h)
    spec = W.ward_radiance(wi_l, wo_l, h_l, th)
    return np.maximum(wi_l[..., 2], 0.0), spec


def colour_equations(samples, sl, B, theta, use=None):
    """Per texel and channel, the 2x2 normal equations (a11, a12, a22, b1, b2), each
    (n,C), of the confidence-weighted least squares for (k_d, k_s); `use` (n,M)
    optionally restricts the samples (e.g. the non-grazing ones of the frame fit)."""
    diff, spec = lobe_bases(samples, sl, B, theta)
    Ic = samples.I[sl].astype(np.float64)
    wc = samples.conf[sl].astype(np.float64)
    if use is not None:
        wc = wc * use[..., None]
    return (np.einsum("nmc,nm,nm->nc", wc, diff, diff, optimize=True),
            np.einsum("nmc,nm,nm->nc", wc, diff, spec, optimize=True),
            np.einsum("nmc,nm,nm->nc", wc, spec, spec, optimize=True),
            np.einsum("nmc,nm,nmc->nc", wc, diff, Ic, optimize=True),
            np.einsum("nmc,nm,nmc->nc", wc, spec, Ic, optimize=True))


def nnls2(a11, a12, a22, b1, b2):
    """Closed-form non-negative least squares in two unknowns (k_d, k_s), elementwise."""
    det = a11 * a22 - a12 * a12
    ok = det > 1e-12 * np.maximum(a11 * a22, 1e-300)
    kd = np.where(ok, (a22 * b1 - a12 * b2) / np.where(ok, det, 1), 0.0)
    ks = np.where(ok, (a11 * b2 - a12 * b1) / np.where(ok, det, 1), 0.0)
    kd_only = np.maximum(b1, 0) / np.where(a11 > 0, a11, 1)
    ks_only = np.maximum(b2, 0) / np.where(a22 > 0, a22, 1)
    # infeasible (or singular): the better of the two faces k_s = 0 and k_d = 0
    bad = ~ok | (kd < 0) | (ks < 0)
    use_kd = (-kd_only * b1) <= (-ks_only * b2)      # cost of each face up to a constant
    kd = np.where(bad, np.where(use_kd, kd_only, 0.0), kd)
    ks = np.where(bad, np.where(use_kd, 0.0, ks_only), ks)
    return kd, ks


def fit_colour(samples, sl, B, theta, use=None):
    """(rho_d, rho_s) (n,C) >= 0 per channel with frame and lobe widths fixed."""
    rows = np.arange(samples.n_texels)[sl]
    step = max(8, POLISH_ELEMENTS // max(samples.n_images, 1))     # pieces in cache
    eq = [np.concatenate(p) for p in zip(*(
        colour_equations(samples, rows[s:s + step], B[s:s + step], theta[s:s + step],
                         None if use is None else use[s:s + step])
        for s in range(0, len(rows), step)))]
    a11, a12, a22, b1, b2 = eq
    # a tiny ridge: a lobe (or diffuse term) with negligible energy at the samples
    # must not take a huge coefficient to fit rounding noise
    kd, ks = nnls2(a11 + 1e-6 * a22, a12, a22 + 1e-6 * a11, b1, b2)
    return np.pi * kd, ks


# ---------------------------------------------------------------- driver

def _fit_chunk(samples, sl, Y, w, n_l, kd, init_normals, psis, alpha0, run, iterations,
               wide, use, polish=None):
    """Starts, best per texel, final LM and colour for the texels `sl` (see fit_ward).
    polish: (samples, rows, Y, w, use, iterations) of every observation (at `rows` of
    those samples) when `samples` is a subset of them: LM from the subset's optimum on
    all, and the colour from all."""
    wi, wo = samples.directions(sl)
    if wi.ndim == 2 and wo.ndim == 2:
        cols = np.any(w > 0, axis=0)      # images no texel of the chunk uses: skip them
        if not cols.all():
            wi, wo, Y, w = wi[cols], wo[cols], Y[:, cols], w[:, cols]
    normals = [n_l, highlight_normals(wi, wo, Y, w, n_l, kd)]
    if init_normals is not None:
        normals.append(init_normals)
    best = None

    def keep(Bk, thk, ck, k):
        nonlocal best
        if best is None:
            best = [Bk, thk, ck, np.full(len(ck), k, dtype=np.int32)]
            return
        better = ck < best[2]
        best[0][better], best[1][better] = Bk[better], thk[better]
        best[2][better], best[3][better] = ck[better], k

    # stage 1: LM from each normal start (tangent psi = 0, anisotropic lobe alpha0)
    for k, n0 in enumerate(normals):
        B0 = W.frames_from(n0, W.reference_tangent(n0))
        th0 = _initial_shape(B0, wi, wo, Y, w, kd, *alpha0)
        keep(*lm_ward(B0, th0, wi, wo, Y, w, **run)[:3], k)
    # stage 2: tangent angle by search (cost only), with the stage-1 lobe and with an
    # anisotropic lobe of the same mean width: psi is the slowest, least convex unknown
    B1, th1 = best[0].copy(), best[1].copy()
    th_aniso = th1.copy()
    mean = 0.5 * (th1[:, W.P_AX] + th1[:, W.P_AY])
    half = 0.5 * np.log(alpha0[0] / alpha0[1])
    th_aniso[:, W.P_AX], th_aniso[:, W.P_AY] = mean + half, mean - half
    th_aniso = np.clip(th_aniso, LOG_BOUNDS[:, 0], LOG_BOUNDS[:, 1])
    h = W.half_vectors(wi, wo)
    dt = run.get("dtype", np.float32)
    wi_d, wo_d, h_d = wi.astype(dt), wo.astype(dt), h.astype(dt)
    Yd, wd = Y.astype(dt), w.astype(dt)
    k = len(normals)
    for th in (th1, th_aniso):
        for psi in psis:
            if psi == 0 and th is th1:
                continue                       # that is the stage-1 result itself
            Bk = _rotate_about_normal(B1, psi)
            ck, _ = _cost(_evaluate(Bk, th, wi_d, wo_d, h_d, False), Yd, wd)
            keep(Bk, th.copy(), ck, k)
            k += 1
    final = dict(run, iterations=iterations)
    Bf, thf, cf, itf, cvf = lm_ward(best[0], best[1], wi, wo, Y, w, **final)
    start = best[3]
    # safety net: texels whose residual stands out (a local minimum, typically a broad
    # lobe) retry every normal start x 3 tangent angles with LM, keeping what is better
    rms = np.sqrt(cf / np.maximum(w.sum(axis=1), 1.0))
    limit = max(RETRY_FACTOR * np.median(rms), np.quantile(rms, 1 - RETRY_FRACTION))
    redo = np.nonzero(rms > limit)[0]
    if redo.size:
        sub = (lambda a: a if a.ndim == 2 else a[redo])
        cands = [n0[redo] for n0 in normals] + [Bf[redo, :, 2]]
        r = _grid_starts(sub(wi), sub(wo), Y[redo], w[redo], cands, kd[redo], alpha0, run)
        Br, thr, cr, itr, cvr = lm_ward(r[0], r[1], sub(wi), sub(wo), Y[redo], w[redo], **final)
        better = cr < cf[redo]
        ib = redo[better]
        Bf[ib], thf[ib], cf[ib], itf[ib], cvf[ib] = (Br[better], thr[better], cr[better],
                                                     itr[better], cvr[better])
        start[ib] = RETRY_START
    if polish is not None:
        samples, sl, Yp, wp, use, n_it = polish
        wi_p, wo_p = samples.directions(sl)
        Bf, thf, cf, itp, cvf = polish_ward(Bf, thf, wi_p, wo_p, Yp, wp, dict(run, iterations=n_it))
        itf = itf + itp
    Bf, thf = canonical(Bf, thf, wide)
    rho_d, rho_s = fit_colour(samples, sl, Bf, thf, use)
    return Bf, thf, cf, itf, cvf, start, rho_d, rho_s


def lobe_reach(B, theta, wi, wo, w, widen=LOBE_WIDEN, eps=LOBE_EPS):
    """(n,M) bool: the observations (w > 0) where the Ward lobe of B, theta, widened
    `widen` times, exceeds `eps` times the Lambertian term, or the light is within
    acos(LOBE_MIN_COS) of the horizon (max(n.wi, 0) bends there): the rest are modelled
    as purely diffuse by polish_ward."""
    th = np.array(theta, dtype=np.float64)
    kd = np.exp(th[:, W.P_KD])
    th[:, W.P_KD] = -np.inf
    th[:, W.P_AX:] += np.log(widen)
    h = W.half_vectors(wi, wo).astype(np.float32)
    wi32, wo32 = np.asarray(wi, np.float32), np.asarray(wo, np.float32)
    wi_l = W.local(B, wi32)
    spec = W.ward_radiance(wi_l, W.local(B, wo32), W.local(B, h), th)
    ci = wi_l[..., 2]
    near = (spec > eps * kd[:, None] * ci) | (ci < LOBE_MIN_COS)
    return near & (np.asarray(w) > 0)


def polish_ward(B, theta, wi, wo, Y, w, run):
    """lm_ward on every observation of n texels (wi, wo (n,M,3)), from a good start:
    the observations the lobe reaches (lobe_reach) are evaluated with the full model,
    the others enter through their DiffuseMoments (exact for I = k_d n.wi), so each
    iteration costs the lobe's observations, not all of them.  Texels run in pieces of
    similar counts of used observations (each padded to its largest: a few texels that
    keep every observation, see _not_grazing, would otherwise pad all) and of at most
    POLISH_ELEMENTS texel-observations (in cache: 2.4x faster than 1024 texels at once).
    Returns as lm_ward."""
    n = len(B)
    count = (np.asarray(w) > 0).sum(axis=1)
    # counts rounded up a ladder 32 * 1.25^k: at most 25% padding in a piece
    rung = np.ceil(np.log(np.maximum(count, 32) / 32) / np.log(1.25) - 1e-9).astype(np.int64)
    out = (np.array(B, dtype=np.float64), np.array(theta, dtype=np.float64), np.zeros(n),
           np.zeros(n, np.int32), np.zeros(n, bool))
    for r in np.unique(rung):
        group = np.nonzero(rung == r)[0]
        step = max(8, POLISH_ELEMENTS // int(32 * 1.25 ** r))
        for s in range(0, len(group), step):
            idx = group[s:s + step]
            res = _polish_piece(out[0][idx], out[1][idx], wi[idx], wo[idx], Y[idx], w[idx], run)
            for o, v in zip(out, res):
                o[idx] = v
    return out


def _polish_piece(B, theta, wi, wo, Y, w, run):
    """polish_ward on one piece of texels."""
    pick = used_images(w)                        # drop the padding of unused images
    at = (lambda a: np.take_along_axis(a, pick if a.ndim == 2 else pick[..., None], axis=1))
    wi, wo, Y, w = at(wi), at(wo), at(Y), at(w)
    near = lobe_reach(B, theta, wi, wo, w)
    far = DiffuseMoments.of(wi, Y, np.where(near, 0.0, w))
    pick = used_images(near.astype(np.float32))
    at = (lambda a: np.take_along_axis(a, pick if a.ndim == 2 else pick[..., None], axis=1))
    return lm_ward(B, theta, at(wi), at(wo), at(Y), np.where(at(near), at(w), 0.0),
                   diffuse=far, **run)


def _grid_starts(wi, wo, Y, w, normals, kd, alpha0, run, psis=(0.0, np.pi / 3, 2 * np.pi / 3)):
    """Best per texel (B, theta, cost) of LM runs from every normal x tangent angle."""
    best = None
    for n0 in normals:
        B0 = W.frames_from(n0, W.reference_tangent(n0))
        th0 = _initial_shape(B0, wi, wo, Y, w, kd, *alpha0)
        for psi in psis:
            Bk, thk, ck, _, _ = lm_ward(_rotate_about_normal(B0, psi), th0, wi, wo, Y, w, **run)
            if best is None:
                best = [Bk, thk, ck]
            else:
                b = ck < best[2]
                best[0][b], best[1][b], best[2][b] = Bk[b], thk[b], ck[b]
    return best


def fit_ward(samples, *, iterations=100, start_iterations=5, psi_starts=6, alpha0=(0.3, 0.12),
             trim=(0.1, 0.1), init_normals=None, chunk=1024, tol=1e-6, dtype=np.float32,
             tangent_axis="wide", max_angle=np.radians(65.0), min_samples=16, workers=None,
             progress=None, lambert=None, subset=None, polish_iterations=8):
    """Fit the Ward + Lambert BRDF with free frame at every texel of `samples` (Section 5).

    Starts: (1) each normal start (Lambertian photometric stereo with `trim` = (dark,
    bright) fractions dropped, the brightest-highlight half vector, and `init_normals`
    (N,3) if given) with an anisotropic lobe `alpha0`, `start_iterations` LM
    iterations each; (2) from the best, psi_starts tangent angles evenly in [0, pi),
    with its lobe and with an anisotropic lobe of the same mean width, are scored by
    cost alone; the best of all per texel then runs up to `iterations` LM iterations.  Chunks of `chunk` texels run on `workers`
    threads (numpy releases the GIL; default: the CPU count, at most 8).
    progress(done, total) is called as chunks finish.
    max_angle (radians): ignore samples whose light or view is farther than this from
    the texel's Lambertian normal (grazing samples, where Fresnel and masking make real
    lobes least Ward-like), unless fewer than min_samples confident ones would remain
    (then the texel keeps all; e.g. the rim of a sphere seen by a fixed camera).
    None keeps every sample.  The default, 65 degrees, took the synth package's
    GGX + Fresnel materials from 6.4 to 1.5 degrees mean normal error and cost the
    DiLiGenT ball 0.1 degree (1.79 -> 1.91).
    tangent_axis: "wide" puts the tangent on the wider lobe axis (alpha_x >= alpha_y),
    "narrow" on the narrower one (alpha_x <= alpha_y, e.g. brushed metal with the
    tangent along the brushing direction).
    lambert: optional (normals (N,3), rho_d (N,C)) of the Lambertian start, when they
    were computed from more observations than `samples` holds (a subset, subset.py).
    subset: optional (N,K) image indices per texel (subset.select; shared directions):
    the starts and the LM (up to `iterations`) run on those observations only, then up
    to `polish_iterations` LM iterations on all of them from that optimum, and the
    colour from all (the subset alone, over-weighting the mirror configuration, left
    the normals 3x worse).
    Returns a `WardFit`.
    """
    if tangent_axis not in ("wide", "narrow"):
        raise ValueError(f"tangent_axis must be 'wide' or 'narrow', got {tangent_axis!r}")
    Y_all, w_all = samples.gray()
    if lambert is None:
        n_l, rho_l, _ = lambertian_normals(samples, trim_dark=trim[0], trim_bright=trim[1])
    else:
        n_l, rho_l = (np.asarray(a, dtype=np.float64) for a in lambert)
    kd_all = 0.8 * rho_l.mean(axis=1) / np.pi
    use = None
    if max_angle is not None:
        use = _not_grazing(samples, n_l, w_all, max_angle, min_samples)
        w_all = w_all * use
    if init_normals is not None:
        init_normals = np.asarray(init_normals, dtype=np.float64).reshape(-1, 3)
    N = samples.n_texels
    C = samples.I.shape[2]
    out_B = np.zeros((N, 3, 3))
    out_theta = np.zeros((N, 4))
    out_cost = np.zeros(N)
    out_it = np.zeros(N, dtype=np.int32)
    out_conv = np.zeros(N, dtype=bool)
    out_start = np.zeros(N, dtype=np.int32)
    rho_d = np.zeros((N, C))
    rho_s = np.zeros((N, C))
    psis = np.arange(psi_starts) * np.pi / max(psi_starts, 1)
    run = dict(iterations=start_iterations, tol=tol, dtype=dtype)

    fit_on, Y_fit, w_fit, use_fit = samples, Y_all, w_all, use
    if subset is not None:
        fit_on = samples.subset(subset)
        Y_fit, w_fit = (np.take_along_axis(a, subset, axis=1) for a in (Y_all, w_all))
        use_fit = None if use is None else np.take_along_axis(use, subset, axis=1)

    def one(sl):
        polish = None
        if subset is not None:          # every observation the texel uses, chunk by chunk
            rows = np.arange(sl.start, sl.stop)
            pick = used_images(w_all[sl])
            at = (lambda a: np.take_along_axis(a[sl], pick, axis=1))
            polish = (samples.take(rows).subset(pick), slice(0, len(rows)), at(Y_all), at(w_all),
                      None if use is None else at(use), polish_iterations)
        res = _fit_chunk(fit_on, sl, Y_fit[sl], w_fit[sl], n_l[sl], kd_all[sl],
                         None if init_normals is None else init_normals[sl], psis, alpha0,
                         run, iterations, tangent_axis == "wide",
                         None if use_fit is None else use_fit[sl], polish)
        (out_B[sl], out_theta[sl], out_cost[sl], out_it[sl], out_conv[sl], out_start[sl],
         rho_d[sl], rho_s[sl]) = res

    map_chunks(one, N, chunk, progress, workers)
    n_conf = np.maximum(w_all.sum(axis=1), 1.0)
    return WardFit(frames=out_B, rho_d=rho_d, rho_s=rho_s, alpha_x=np.exp(out_theta[:, 2]),
                   alpha_y=np.exp(out_theta[:, 3]), rms=np.sqrt(out_cost / n_conf),
                   iterations=out_it, converged=out_conv, start=out_start,
                   index=samples.index, shape=samples.shape)


def used_images(w):
    """(N, L) indices of the images each texel's fit uses (w > 0) first, in image order,
    L the most any texel uses (the rest of a row: unused images, weight 0): the same
    cost as all M images, without computing the zeros (grazing and unlit samples)."""
    used = w > 0
    L = max(int(used.sum(axis=1).max(initial=0)), 1)
    return np.argsort(~used, axis=1, kind="stable")[:, :L]


def _not_grazing(samples, n_ref, w, max_angle, min_samples):
    """(N,M) 0/1 weights: light and view within max_angle of n_ref (see fit_ward)."""
    c = np.cos(max_angle)
    keep = np.empty(w.shape, dtype=bool)
    for s in range(0, len(n_ref), 8192):
        sl = slice(s, min(s + 8192, len(n_ref)))
        wi, wo = samples.directions(sl)
        n = n_ref[sl]
        ci = n @ wi.T if wi.ndim == 2 else np.einsum("ni,nmi->nm", n, wi)
        co = n @ wo.T if wo.ndim == 2 else np.einsum("ni,nmi->nm", n, wo)
        keep[sl] = (ci > c) & (co > c)
    enough = ((keep & (w > 0)).sum(axis=1) >= min_samples)[:, None]
    return np.where(enough, keep, True).astype(w.dtype)


def canonical(B, theta, wide=True):
    """Order the lobe so alpha_x >= alpha_y (wide=True: the tangent is the wider axis)
    or alpha_x <= alpha_y (wide=False), swapping and turning the tangent by 90 degrees
    where needed: (alpha_x, alpha_y, psi) and (alpha_y, alpha_x, psi + pi/2) are the
    same BRDF."""
    swap = theta[:, W.P_AX] < theta[:, W.P_AY]
    if not wide:
        swap = theta[:, W.P_AX] > theta[:, W.P_AY]
    B, theta = B.copy(), theta.copy()
    t, b = B[swap, :, 0].copy(), B[swap, :, 1].copy()
    B[swap, :, 0], B[swap, :, 1] = b, -t
    theta[swap, W.P_AX], theta[swap, W.P_AY] = theta[swap, W.P_AY], theta[swap, W.P_AX]
    return B, theta


def angular_error(a, b, axial=False):
    """Angle (radians) between unit vectors a, b (..., 3); axial=True: mod pi (tangent
    lines, where t and -t are the same)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    c = np.sum(a * b, axis=-1)
    if axial:
        c = np.abs(c)
    return np.arccos(np.clip(c, -1.0, 1.0))


def tangent_error(t_fit, t_true, normal):
    """Angle (radians, in [0, pi/2]) between tangent lines after projecting both onto
    the tangent plane of `normal` (mod 180 degrees)."""
    n = normal / np.linalg.norm(normal, axis=-1, keepdims=True)
    p = [v - np.sum(v * n, axis=-1, keepdims=True) * n for v in (t_fit, t_true)]
    return angular_error(p[0], p[1], axial=True)
