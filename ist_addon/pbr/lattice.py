"""Per-texel Principled maps from a lattice on the simplex of the weights (issue 12, item 2).

A texel's BRDF is its weights times the bases (Tree 1). With T_t its weights over the
scales g_t the bases were fitted at (texels.fit_gains), s = sum_t T_t and a_t = T_t / s,

    f(x) = s sum_t a_t rho_t ~ s sum_t a_t P_t         (P_t: basis t's Principled fit)

so the one Principled BSDF that stands for the texel is a function phi(a) of a alone; the
scale s is carried by base colour and specular level, as in texels.blend_maps. phi is
fitted at the nodes of the lattice {a : a_t in {0, 1/n, ..., 1}, sum a_t = 1} (n = STEPS)
that some texel needs, and interpolated barycentrically in the Kuhn (Freudenthal)
triangulation of the simplex (`kuhn`): exact at the nodes, continuous between them. The
nodes with one a_t = 1 are the basis fits themselves.

At a node, phi(a) is fitted to the Mix Shader of the basis fits, sum_t a_t P_t:

1. on cells over the whole hemisphere of the tree's grid, weighted by their solid angle
   (grid.dw, cosines included), since the basis models are defined everywhere and the
   material must hold under any light, not only at the measured directions;
2. from the blend of the basis parameters at a (texels.blend_maps), by
   texels.refit_texel;
3. then its base colour (the model is linear in it below the F0 clip) solved so that the
   directional albedo at the views ALBEDO_VIEWS matches the mixture's: least squares on
   the cells alone trades the diffuse level for the shape of the lobes, and under a sky
   the albedo is most of the picture.

Why not blend the parameters: a Principled BSDF with blended roughness and metallic is
not the mix of two Principled BSDFs. On the virtual gantry's sample (tools/roundtrip_pbr.py,
32x32, 757 of 1024 texels mixed), the *true* parameters blended by the *true* masks render
the sky + two point lights + cube scene at relative RMS 0.109 against the original; a
per-texel refit on hemisphere cells alone 0.131 (the blue channel 10% low under the sky);
this lattice, on the same true parameters and masks, 0.059. With the tree's own fitted
bases (make bench-pbr): blend 0.081, lattice 0.077.
"""

import numpy as np

from ..threads import single_thread
from . import fit as F
from .texels import blend_maps, fit_gains, refit_texel, weight_shares

STEPS = 3                   # lattice nodes at multiples of 1/STEPS of each weight
CANDIDATES = 40000          # hemisphere cells the node fits choose from
ALBEDO_VIEWS = (0.0, 25.0, 50.0, 70.0)     # theta_o (degrees), at phi_o 0 and 90
ALBEDO_RAYS = 16            # incident directions per view: ALBEDO_RAYS x 2 ALBEDO_RAYS


# ---------------------------------------------------------------- the lattice

def kuhn(a, n):
    """a (N, K) on the simplex -> (nodes (N, K, K) int, lam (N, K)): per point the K
    lattice nodes (counts summing to n) of the Kuhn simplex around it, and its barycentric
    weights there (sum 1, >= 0).

    In cumulative coordinates c_j = n (a_0 + ... + a_j), j < K - 1, the simplex is the
    ordered region 0 <= c_0 <= ... <= c_{K-2} <= n, a union of Kuhn simplices of the unit
    cubes: from the floor f, add the unit vectors in decreasing order of the fractional
    parts r (ties: the higher coordinate first, which keeps every vertex ordered)."""
    a = np.asarray(a, np.float64)
    N, K = a.shape
    if K == 1:
        return np.full((N, 1, 1), n, np.int64), np.ones((N, 1))
    c = np.clip(n * np.cumsum(a, 1)[:, :-1], 0.0, n)
    c = np.maximum.accumulate(c, axis=1)                   # rounding: keep it ordered
    f = np.minimum(np.floor(c), n - 1)
    r = c - f
    order = (K - 2) - np.argsort(-r[:, ::-1], axis=1, kind="stable")   # ties: high first
    rs = np.take_along_axis(r, order, 1)                   # descending
    lam = np.concatenate([1.0 - rs[:, :1], rs[:, :-1] - rs[:, 1:], rs[:, -1:]], 1)
    v = np.repeat(f[:, None, :], K, 1).astype(np.int64)    # (N, K vertices, K - 1)
    for m in range(1, K):
        v[:, m] = v[:, m - 1]
        v[np.arange(N), m, order[:, m - 1]] += 1
    full = np.concatenate([np.zeros((N, K, 1), np.int64), v, np.full((N, K, 1), n, np.int64)], 2)
    return np.diff(full, axis=2), np.clip(lam, 0.0, 1.0)


def node_keys(nodes, n):
    """Counts (..., K) -> one integer per node."""
    return nodes @ ((n + 1) ** np.arange(nodes.shape[-1], dtype=np.int64))


# ---------------------------------------------------------------- the node fits

def hemisphere_cells(grid, fits, seed=0):
    """The grid's cells above the horizon, weighted by their dw, with the basis fits' values:
    Cells (fit.py), rho (K, M, 3) = P_t at the cells. At most CANDIDATES, drawn at random
    and weighted up, before fit.fit_cells picks the fit's subset."""
    idx = np.flatnonzero(grid.horizon_ok())
    w = grid.dw(sub=1)[idx]             # midpoint rule: a weight, not the energy integral
    keep = w > 0
    idx, w = idx[keep], w[keep]
    if idx.size > CANDIDATES:
        pick = np.sort(np.random.default_rng(seed).choice(idx.size, CANDIDATES, replace=False))
        idx, w = idx[pick], w[pick] * (idx.size / CANDIDATES)
    wi_all, wo_all = grid.centre_dirs()
    wi, wo = wi_all[idx], wo_all[idx]
    rho = np.stack([F.cell_model(f.params, wi, wo, 0) for f in fits])
    return F.fit_cells(F.Cells(wi, wo, w, rho, idx), seed=seed)


def _albedo_rays():
    """(wi (R, 3), wos (V, 3)): cosine-distributed incident directions on a stratified grid,
    and the views of ALBEDO_VIEWS."""
    m = ALBEDO_RAYS
    u1, u2 = np.meshgrid((np.arange(m) + 0.5) / m, (np.arange(2 * m) + 0.5) / (2 * m), indexing="ij")
    r, phi = np.sqrt(u1.ravel()), 2 * np.pi * u2.ravel()
    wi = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1.ravel())], -1)
    t = np.radians(ALBEDO_VIEWS)
    wos = np.concatenate([np.stack([np.sin(t), np.zeros_like(t), np.cos(t)], -1),
                          np.stack([np.zeros_like(t), np.sin(t), np.cos(t)], -1)])
    return wi, wos


def directional_albedo(params, wi, wos):
    """(..., V, 3) pi times the mean over the cosine-distributed wi of f_r(wi, wo), each wo:
    the fraction of a uniform sky reflected toward wo."""
    out = []
    for wo in wos:
        out.append(np.pi * F.cell_model(params, wi, np.broadcast_to(wo, wi.shape), 1).mean(-2))
    return np.stack(out, -2)


def match_albedo(params, target, wi, wos, iterations=3):
    """params {name: (N, ...)} with base_color re-solved (N, 3) so that the directional
    albedo matches target (N, V, 3) in cosine-of-view-weighted least squares."""
    p = dict(params)
    b = np.asarray(p["base_color"], float).copy()
    wv = wos[:, 2][None, :, None]
    R0 = directional_albedo({**p, "base_color": np.zeros_like(b)}, wi, wos)
    R1 = directional_albedo({**p, "base_color": np.ones_like(b)}, wi, wos)
    slope = np.maximum(R1 - R0, 1e-9)
    for _ in range(iterations):
        Rb = directional_albedo({**p, "base_color": b}, wi, wos)
        b = np.clip(b + np.sum(wv * slope * (target - Rb), 1) / np.sum(wv * slope ** 2, 1), 0, 1)
    p["base_color"] = b
    return p


def fit_nodes(nodes, n, fits, names, grid, progress=None):
    """phi at the nodes (M, K) counts: {name: (M,) or (M, 3)}. Nodes of one basis take its
    fit; the others are fitted (module docstring)."""
    frac = nodes / n
    gains = fit_gains(fits)
    start = blend_maps((frac.T[:, :, None, None] * gains[:, None, None, :]), fits, names)
    out = {k: np.asarray(v, np.float64)[:, 0].copy() for k, v in start.items()}
    mixed = np.flatnonzero(frac.max(1) < 1.0)
    if mixed.size:
        cells = hemisphere_cells(grid, fits)
        target = np.einsum("mk,kcl->mcl", frac[mixed], cells.rho)
        wi, wos = _albedo_rays()
        basis_alb = np.stack([directional_albedo(f.params, wi, wos) for f in fits])
        alb = np.einsum("mk,kvl->mvl", frac[mixed], basis_alb)
        for j, m in enumerate(mixed):
            p = refit_texel(cells, target[j], {k: v[m] for k, v in out.items()}, names)
            p = {k: np.asarray(v, float)[None] for k, v in p.items()}
            with single_thread():
                p = match_albedo(p, alb[j][None], wi, wos)
            for k in names:
                out[k][m] = p[k][0]
            if progress is not None:
                progress(j + 1, mixed.size, f"lattice node {j + 1}/{mixed.size}")
    if "anisotropic_rotation" in out:
        out["anisotropic_rotation"] = np.mod(out["anisotropic_rotation"], 0.5)
    return out


# ---------------------------------------------------------------- the texel maps

def lattice_maps(weights, fits, names, grid, n=STEPS, progress=None):
    """weights (K, H, W, C) -> {name: (H, W) or (H, W, 3)} float32, like blend_maps but
    phi fitted on the lattice and interpolated (module docstring)."""
    Wc, s, a = weight_shares(weights, fits)
    K, H, W = Wc.shape[:3]
    sc = Wc.sum(0).reshape(H * W, 3)                       # per-channel scale
    s = s.ravel()
    live = np.flatnonzero(s > 0)
    if live.size == 0:                                      # no material anywhere
        return blend_maps(weights, fits, names)
    a = a.reshape(K, H * W)[:, live].T
    nodes, lam = kuhn(a, n)
    keys = node_keys(nodes, n)
    used = lam > 1e-9
    uk, first = np.unique(keys[used], return_index=True)
    phi = fit_nodes(nodes[used][first], n, fits, names, grid, progress)
    # vertices of zero weight need no fit: any node stands in for them
    at = np.minimum(np.searchsorted(uk, keys), max(uk.size - 1, 0))
    lam = np.where(used, lam, 0.0)

    def mix(v, by=None):
        """Barycentric interpolation of node values v; `by`: weighted by those node values."""
        if by is None:
            return np.einsum("nm,nm...->n...", lam, v[at])
        wt = lam * by[at]
        tot = wt.sum(1)
        return np.einsum("nm,nm->n", wt, v[at]) / np.where(tot > 1e-12, tot, 1.0)
    out = {}
    for k in names:
        if k == "anisotropic_rotation":
            ang = 4 * np.pi * phi[k]
            an = phi["anisotropic"]
            val = np.mod(np.arctan2(mix(an * np.sin(ang)), mix(an * np.cos(ang))) / (4 * np.pi), 0.5)
        elif k == "coat_roughness":
            val = np.where(mix(phi["coat_weight"]) > 1e-6, mix(phi[k], phi["coat_weight"]),
                           F.PARAMS[k][3])
        else:
            val = mix(phi[k])
        full = np.empty((H * W,) + val.shape[1:])
        full[:] = F.PARAMS[k][3] if k != "base_color" else 0.0
        full[live] = val
        out[k] = full
    out["base_color"] = np.clip(out["base_color"] * sc, 0, 1)
    if "specular_ior_level" in out:            # a metal has no dielectric layer to scale
        lev = out["specular_ior_level"]
        metal = out["metallic"] >= 1.0 - 1e-6
        out["specular_ior_level"] = np.clip(np.where(metal, lev, lev * np.where(s > 0, s, 1)), 0, 1)
    return {k: v.reshape((H, W) + v.shape[1:]).astype(np.float32) for k, v in out.items()}
