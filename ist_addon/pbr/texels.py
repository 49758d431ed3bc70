"""Per-texel Principled parameter maps from the per-basis fits (issue 12, item 2).

A texel's BRDF is its weights times the bases, f(x) = sum_t T_t(x) rho_t (Tree 1). Its
Principled parameters are a blend of the bases' parameters in the space where the
Principled BSDF is (nearly) linear in them: with T_t the weights over the scale g_t
basis t was fitted at (fit_gains; the purest texels' weight, so T_t ~ 1 for the pure
material), s(x) = sum_t T_t(x) and a_t = T_t / s,

    base_color    = sum_t T_t b_t (per channel: colour weights tint it)      linear
    metallic      = sum_t a_t m_t           (the node mixes metal and dielectric linearly)
    specular_ior_level = s sum_t a_t (1 - m_t) l_t / sum_t a_t (1 - m_t)    (F0 = 0.08 l)
    specular_tint = sum_t a_t (1 - m_t) t_t / sum_t a_t (1 - m_t), metals: sum_t a_t t_t
    roughness     sum_t a_t r_t (an F0-weighted mean measured worse: 0.88 vs 0.70)
    coat_roughness   a cw-weighted mean; coat_weight sum_t a_t cw_t
    anisotropic   sum_t a_t an_t; rotation: the mean of the doubled angle (period 1/2)

`blend_maps` is vectorised numpy (256x256 texels in well under a second). It is the start
of the maps fit_tree writes (lattice.py: one Principled per node of the weight simplex,
fitted to the mix of the bases); `refit_texel` fits one texel (or node) from its blend
(scipy least_squares), and `compare_methods` measures what the blend loses on held-out
directions (`heldout`).
"""

import numpy as np
from scipy.optimize import least_squares

from ..evaluate import eval_leaf, half_diff_coords
from ..rusink import HALF_PI, from_rusink
from ..threads import single_thread
from . import fit as F

MAP_NAMES = ("base_color", "metallic", "roughness", "specular_ior_level", "specular_tint",
             "anisotropic", "anisotropic_rotation", "coat_weight", "coat_roughness")


def used_names(fits, anisotropic):
    """The parameters the maps carry: the base set, anisotropy on the anisotropic grid,
    the coat when a basis uses it."""
    names = list(F.BASE) + (list(F.ANISO) if anisotropic else [])
    if any("coat_weight" in f.params for f in fits):
        names += list(F.COAT)
    return tuple(names)


def _basis_arrays(fits, names):
    out = {}
    for n in names:
        c, _, _, default = F.PARAMS[n]
        out[n] = np.array([np.broadcast_to(np.asarray(f.params.get(n, default), float), (c,))
                           for f in fits])           # (K, c)
    return out


def fit_gains(fits):
    """(K, 3) the scale each basis was fitted at (BasisFit.gain or params.json "gain"; 1
    when absent): the blend divides the weights by it."""
    out = []
    for f in fits:
        g = getattr(f, "gain", None)
        out.append(np.broadcast_to(np.asarray(1.0 if g is None else g, float), (3,)))
    return np.array(out)


def weight_shares(weights, fits):
    """weights (K, H, W, C), C 1 or 3 -> (Wc (K, H, W, 3) the weights over the scale g_t each
    basis was fitted at (fit_gains), s (H, W) their channel-mean sum, a (K, H, W) = Wc / s
    channel-mean: the shares of the bases, 0 where s is)."""
    Wc = np.asarray(weights, np.float64)
    Wc = np.broadcast_to(Wc, Wc.shape[:3] + (3,)) if Wc.shape[-1] == 1 else Wc
    Wc = Wc / fit_gains(fits)[:, None, None, :]
    wl = Wc.mean(-1)                                    # (K, H, W)
    s = wl.sum(0)
    return Wc, s, wl / np.where(s > 0, s, 1.0)


def blend_maps(weights, fits, names):
    """weights (K, H, W, C), C 1 or 3 -> {name: (H, W) or (H, W, 3)} float32. A basis
    fitted at scale g_t (fit_gains) enters with weight T_t / g_t."""
    P = _basis_arrays(fits, names)
    Wc, s, a = weight_shares(weights, fits)
    m = P["metallic"][:, 0]
    d = 1.0 - m
    ad = np.tensordot(d, a, 1)                          # dielectric share (H, W)
    adw = np.where(ad > 1e-6, ad, 1.0)

    def mean(v, wt=None):
        wt = a if wt is None else wt
        return np.tensordot(v, wt, (0, 0))
    out = {"base_color": np.clip(np.einsum("kc,khwc->hwc", P["base_color"], Wc), 0, 1),
           "metallic": mean(m),
           "roughness": mean(P["roughness"][:, 0])}
    lev = s * mean(d * P["specular_ior_level"][:, 0]) / adw
    out["specular_ior_level"] = np.clip(np.where(ad > 1e-6, lev, 0.5), 0, 1)
    tint_d = np.moveaxis(mean(d[:, None] * P["specular_tint"]), 0, -1) / adw[..., None]
    tint_m = np.moveaxis(mean(P["specular_tint"]), 0, -1)
    out["specular_tint"] = np.clip(np.where((ad > 1e-6)[..., None], tint_d, tint_m), 0, 1)
    if "anisotropic" in names:
        an = P["anisotropic"][:, 0]
        ang = 4 * np.pi * P["anisotropic_rotation"][:, 0]
        out["anisotropic"] = mean(an)
        c, sn = mean(an * np.cos(ang)), mean(an * np.sin(ang))
        out["anisotropic_rotation"] = np.mod(np.arctan2(sn, c) / (4 * np.pi), 0.5)
    if "coat_weight" in names:
        cw = P["coat_weight"][:, 0]
        out["coat_weight"] = np.clip(mean(cw), 0, 1)
        acw = mean(cw)
        out["coat_roughness"] = np.where(acw > 1e-6, mean(cw * P["coat_roughness"][:, 0]) /
                                         np.where(acw > 1e-6, acw, 1), F.PARAMS["coat_roughness"][3])
    empty = s <= 0                                      # no material: defaults, black
    for n in names:
        if n != "base_color":
            out[n] = np.where(empty[..., None] if out[n].ndim == 3 else empty,
                              F.PARAMS[n][3], out[n])
    return {n: out[n].astype(np.float32) for n in names}


def texel_target(weights_flat, rho):
    """weights (K, N, C) at N texels, rho (K, M, 3) -> the texels' f_r (N, M, 3)."""
    w = np.asarray(weights_flat, np.float64)
    w = np.broadcast_to(w, w.shape[:2] + (3,)) if w.shape[-1] == 1 else w
    return np.einsum("knc,kmc->nmc", w, rho)


def refit_texel(cells, target, start, names):
    """One texel's parameters fitted to its own BRDF `target` (M, 3) on `cells`, from the
    blend `start` {name: value}."""
    L = F.Layout(names)
    prob = F.Problem(L, cells, target)
    x0 = np.clip(L.pack(start), L.lo, L.hi)
    with single_thread():
        r = least_squares(prob.fun, x0, jac=prob.jac, bounds=(L.lo, L.hi), loss="soft_l1",
                          f_scale=0.5, x_scale="jac", max_nfev=40, xtol=1e-6, ftol=1e-7)
    return L.unpack(r.x)


# ---------------------------------------------------------------- held-out directions

def heldout(grid, conf, n, seed=1):
    """(wi, wo, weight) at n random points inside measured cells (drawn by confidence,
    uniform inside the cell in its fractional coordinates): not the fit's centres."""
    rng = np.random.default_rng(seed)
    ok = (conf > F.CONF_MIN) & grid.horizon_ok()
    idx = np.flatnonzero(ok)
    cell = rng.choice(idx, n, p=conf[idx] / conf[idx].sum())
    sub = np.stack(np.unravel_index(cell, grid.shape), -1) + rng.uniform(-0.5, 0.5, (n, len(grid.shape)))
    if grid.kind == "isotropic":
        nh, nd, npd = grid.shape
        u = np.clip((sub[:, 0] + 0.5) / nh, 0, 1)
        th = HALF_PI * u * u
        ph = rng.uniform(0, 2 * np.pi, n)
        td, pd = (sub[:, 1] + 0.5) / nd * HALF_PI, (sub[:, 2] + 0.5) / npd * np.pi
    else:
        n_p, nd, npd = grid.shape[0], grid.shape[2], grid.shape[3]
        px, py = (sub[:, 0] + 0.5) / n_p * 2 - 1, (sub[:, 1] + 0.5) / n_p * 2 - 1
        r2 = px * px + py * py
        th = np.arccos(np.clip((1 - r2) / (1 + r2), -1, 1))
        ph = np.arctan2(py, px)
        td, pd = (sub[:, 2] + 0.5) / nd * HALF_PI, (sub[:, 3] + 0.5) / npd * np.pi
        keep = r2 < 1
        th, ph, td, pd, cell = th[keep], ph[keep], td[keep], pd[keep], cell[keep]
    wi, wo = from_rusink(th, ph, np.clip(td, 0, HALF_PI), pd)
    up = (wi[:, 2] > 0.02) & (wo[:, 2] > 0.02)
    wi, wo, cell = wi[up], wo[up], cell[up]
    return wi, wo, conf[cell] * wi[:, 2] * wo[:, 2]


def tree_at(tree, wi, wo):
    """(K, M, 3) the tree's tabular bases at directions (local frame)."""
    coords = half_diff_coords(wi, wo)
    out = []
    for b in tree.bases:
        v = eval_leaf(b.tabular, coords)
        out.append(np.broadcast_to(v, v.shape[:-1] + (3,)))
    return np.stack(out)


def texel_errors(params, target, wi, wo, w):
    """Relative RMS (N,) of each texel's Principled {name: (N,...)} against target (N, M, 3)."""
    P = F.cell_model(params, wi, wo, 1)
    num = np.sum(w[None, :, None] * (P - target) ** 2, (1, 2))
    den = np.sum(w[None, :, None] * target ** 2, (1, 2))
    return np.sqrt(num / np.maximum(den, 1e-300))


def compare_methods(tree, fits, names, cells, conf, grid, n_texels=48, n_dirs=3000, seed=2):
    """Blend against per-texel refit on `n_texels` texels of the mask: relative RMS on
    held-out directions against the texel's tree BRDF. Returns a dict of figures."""
    rng = np.random.default_rng(seed)
    H, W = tree.shape
    inside = np.flatnonzero(tree.mask.ravel()) if tree.mask is not None else np.arange(H * W)
    inside = inside[tree.weights.reshape(tree.n_terms, H * W, -1)[:, inside].sum((0, 2)) > 0]
    pick = np.sort(rng.choice(inside, min(n_texels, inside.size), replace=False))
    blend = blend_maps(tree.weights, fits, names)
    bp = {n: v.reshape((H * W,) + v.shape[2:])[pick] for n, v in blend.items()}
    wflat = tree.weights.reshape(tree.n_terms, H * W, -1)[:, pick]
    wi, wo, w = heldout(grid, conf, n_dirs)
    truth = texel_target(wflat, tree_at(tree, wi, wo))
    e_blend = texel_errors(bp, truth, wi, wo, w)
    fit_target = texel_target(wflat, cells.rho)
    refit = [refit_texel(cells, fit_target[i], {n: v[i] for n, v in bp.items()}, names)
             for i in range(len(pick))]
    rp = {n: np.stack([r[n] for r in refit]) for n in names}
    e_refit = texel_errors(rp, truth, wi, wo, w)
    return {"n_texels": int(len(pick)), "n_dirs": int(w.size),
            "blend_median": float(np.median(e_blend)), "blend_mean": float(e_blend.mean()),
            "blend_p90": float(np.percentile(e_blend, 90)),
            "refit_median": float(np.median(e_refit)), "refit_mean": float(e_refit.mean()),
            "refit_p90": float(np.percentile(e_refit, 90))}
