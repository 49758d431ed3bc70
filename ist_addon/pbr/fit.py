"""Fit Blender's Principled BSDF to the basis BRDFs of a shade tree (issue 12, item 2).

Each basis rho_t (Section 3, Tree 1) is a table on the tree's grid (grid.py): the
isotropic (theta_h, theta_d, phi_d) grid or the anisotropic parabolic map of w_h times
(theta_d, phi_d). A cell's value is the capture's f_r near the cell centre's (w_i, w_o)
pairs, *folded* in phi_d (grid.py: the cell of phi_d holds the samples of phi_d and of
phi_d + pi, i.e. of (w_i, w_o) and of (w_o, w_i)). The Principled BSDF is not
reciprocal, so the model of a cell is the mean of eval at both orders.

The fit is a bounded robust least squares (scipy.optimize.least_squares, 'trf', soft-L1
loss) on the measured cells (cells.py) with the residual

    r_c = sqrt(conf_c cos_i cos_o) (P_c - rho_c)       per channel, f_r in 1/sr

i.e. the confidence-weighted error of the radiance, as the tree's own levels are fitted
(levels.radiance_weight), with a cosine each side since the cell is both orders. Starts:
a batch of candidate (metallic, roughness) pairs, whose base colour is solved by linear
least squares (the Principled is linear in Base Color up to the F0 clip); the best
N_STARTS go to least_squares, each with metallic pinned to its class (0 or 1): a
metal is kept only if it lowers the error by METAL_GAIN over the dielectric (a rough
metal mimics a diffuse surface), and metallic is then freed only if that lowers the
error by METAL_GAIN too. (Measured on the virtual gantry's terracotta, whose tabular
basis holds some of the brass highlight: the free fit gave metallic 0.48, the class
first 0.) tree_fit fits each basis at its purest texels' scale (rho_t g_t, purity.py),
so base colour is an albedo, not clipped at 1 by the energy conservation's scale
(Section 4.3.1); BasisFit.gain keeps g_t for the blend (texels.py). Coat is tried from the best fit and kept if it lowers the
error by COAT_GAIN ("if it pays"). The Jacobian is by forward differences, all columns
in one batched evaluation.

Parameters (Blender socket names): base_color, metallic, roughness, specular_ior_level,
specular_tint; anisotropic and anisotropic_rotation on the anisotropic grid (the tangent
is the tree's tangent map, +x of the texel frame); coat_weight and coat_roughness when the
coat pays. IOR stays 1.5 (Specular IOR Level covers F0), Diffuse Roughness 0, Coat IOR
1.5, distribution MULTI_GGX (the node's default).
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from ..grid import AnisoGrid, IsoGrid
from ..threads import single_thread
from .principled import Principled, eval_principled

MODEL_VERSION = 1
DISTRIBUTION = "MULTI_GGX"
CONF_MIN = 0.05         # cells below this confidence are not measured
N_FIT = 400             # cells in the fit (top N_TOP per basis by weighted energy, rest random)
N_TOP = 80
N_STARTS = 2
COAT_TRY = 0.03         # try a coat when the relative error is above this
COAT_GAIN = 0.15        # keep it when it lowers the error by at least this fraction
METAL_GAIN = 0.15       # a free (fractional) metallic must lower the error by this fraction
REG = 0.02              # pull of specular_tint toward white, level toward 0.5 (they trade off)
ROUGH_MIN = 0.03

# name, channels, lower, upper, default
PARAMS = {
    "base_color": (3, 0.0, 1.0, 0.5),
    "metallic": (1, 0.0, 1.0, 0.0),
    "roughness": (1, ROUGH_MIN, 1.0, 0.5),
    "specular_ior_level": (1, 0.0, 1.0, 0.5),
    "specular_tint": (3, 0.0, 1.0, 1.0),
    "anisotropic": (1, 0.0, 1.0, 0.0),
    "anisotropic_rotation": (1, 0.0, 0.5, 0.0),
    "coat_weight": (1, 0.0, 1.0, 0.0),
    "coat_roughness": (1, ROUGH_MIN, 1.0, 0.03),
}
# Anisotropic Rotation is periodic: the GGX lobe is the same after half a turn. The fit
# lets it run a quarter period past either end of [0, 1/2) (a lobe near 0 may be reached
# from either side) and wraps the result (_as_params).
PERIODIC = {"anisotropic_rotation": 0.5}
BASE = ("base_color", "metallic", "roughness", "specular_ior_level", "specular_tint")
ANISO = ("anisotropic", "anisotropic_rotation")
COAT = ("coat_weight", "coat_roughness")


class Layout:
    """The order of the fitted parameters in the vector x; `fixed` {name: value} are held
    (not in x) and added by unpack."""

    def __init__(self, names, fixed=None):
        self.fixed = dict(fixed or {})
        self.names = tuple(n for n in names if n not in self.fixed)
        self.slices, i = {}, 0
        for n in self.names:
            c = PARAMS[n][0]
            self.slices[n] = slice(i, i + c)
            i += c
        self.size = i
        pad = {n: PERIODIC[n] / 2 if n in PERIODIC else 0.0 for n in self.names}
        self.lo = np.concatenate([np.full(PARAMS[n][0], PARAMS[n][1] - pad[n]) for n in self.names])
        self.hi = np.concatenate([np.full(PARAMS[n][0], PARAMS[n][2] + pad[n]) for n in self.names])

    def pack(self, params):
        return np.concatenate([np.broadcast_to(np.asarray(params.get(n, PARAMS[n][3]), float),
                                               (PARAMS[n][0],)) for n in self.names])

    def unpack(self, x):
        """x (..., size) -> {name: (...) or (..., 3)}."""
        out = {n: (x[..., s] if PARAMS[n][0] == 3 else x[..., s.start])
               for n, s in self.slices.items()}
        for n, v in self.fixed.items():
            out[n] = np.broadcast_to(np.asarray(v, float), x.shape[:-1] +
                                     ((3,) if PARAMS[n][0] == 3 else ()))
        return out


def principled(values, extra_axes=0):
    """A Principled from {name: array}; scalars get `extra_axes` trailing axes and
    colours one before their channel axis, so they broadcast against directions."""
    kw = {}
    for n, v in values.items():
        v = np.asarray(v, float)
        if PARAMS[n][0] == 3:
            kw[n] = v.reshape(v.shape[:-1] + (1,) * extra_axes + (3,))
        else:
            kw[n] = v.reshape(v.shape + (1,) * extra_axes)
    return Principled(distribution=DISTRIBUTION, **kw)


def cell_model(values, wi, wo, extra_axes=1):
    """Folded-cell model: mean of f_r at (wi, wo) and (wo, wi), (..., M, 3)."""
    p = principled(values, extra_axes)
    a = np.concatenate([wi, wo])
    b = np.concatenate([wo, wi])
    f = eval_principled(p, a, b) / np.maximum(a[:, 2], 1e-6)[:, None]
    M = wi.shape[0]
    return 0.5 * (f[..., :M, :] + f[..., M:, :])


# ---------------------------------------------------------------- the cells of the fit

def tree_grid(tree):
    """The grid the tree's tabular leaves live on (tree.json options.grid)."""
    g = tree.options.get("grid") or {}
    shape = g.get("shape")
    if g.get("kind") == "anisotropic":
        # shape is (n_p, n_p, n_theta_d, n_phi_d): the parabolic map is square
        return AnisoGrid(shape[0], shape[2], shape[3]) if shape else AnisoGrid()
    return IsoGrid(*shape) if shape else IsoGrid()


def basis_tables(tree, grid):
    """(K, n_cells, 3) f_r of every basis at the cell centres (gray leaves broadcast)."""
    out = []
    for k, b in enumerate(tree.bases):
        if b.tabular is None:
            from ..errors import ISTError
            raise ISTError(f"basis {k}: the tree keeps no tabular BRDF to fit")
        v = np.asarray(b.tabular.values, np.float64).reshape(grid.n_cells, -1)
        out.append(np.broadcast_to(v, (grid.n_cells, 3)) if v.shape[1] == 1 else v)
    return np.stack(out)


@dataclass
class Cells:
    """The cells of a fit: directions, per-cell weight and the tables there."""
    wi: np.ndarray          # (M, 3)
    wo: np.ndarray
    weight: np.ndarray      # (M,) conf cos_i cos_o times the sampling weight
    rho: np.ndarray         # (K, M, 3)
    index: np.ndarray       # (M,) cell indices


def measured_cells(grid, rho, conf):
    """All measured cells (conf > CONF_MIN): for the error figures."""
    wi_all, wo_all = grid.centre_dirs()
    idx = np.flatnonzero((conf > CONF_MIN) & grid.horizon_ok())
    wi, wo = wi_all[idx], wo_all[idx]
    w = conf[idx] * wi[:, 2] * wo[:, 2]
    return Cells(wi, wo, w, rho[:, idx], idx)


def fit_cells(all_cells, n_fit=N_FIT, n_top=N_TOP, seed=0):
    """A subset of the measured cells for the fit: per basis the n_top of largest weighted
    energy (the specular peaks), the rest drawn at random and weighted up so that the
    subset's weighted sums estimate the full ones."""
    M = all_cells.weight.size
    if M <= n_fit:
        return all_cells
    energy = all_cells.weight[None] * np.sum(all_cells.rho ** 2, -1)
    top = np.unique(np.argsort(-energy, axis=1)[:, :n_top].ravel())
    rest = np.setdiff1d(np.arange(M), top)
    n_rand = max(n_fit - top.size, 1)
    pick = np.sort(np.random.default_rng(seed).choice(rest, min(n_rand, rest.size), replace=False))
    sel = np.concatenate([top, pick])
    w = all_cells.weight[sel].copy()
    w[top.size:] *= rest.size / pick.size
    c = all_cells
    return Cells(c.wi[sel], c.wo[sel], w, c.rho[:, sel], c.index[sel])


# ---------------------------------------------------------------- one basis

def rel_error(P, T, w):
    """Weighted relative RMS sqrt(sum w |P - T|^2 / sum w |T|^2) and the absolute RMS."""
    num = np.sum(w[:, None] * (P - T) ** 2)
    den = np.sum(w[:, None] * T ** 2)
    ws = max(np.sum(w) * 3, 1e-300)
    return float(np.sqrt(num / max(den, 1e-300))), float(np.sqrt(num / ws))


class Problem:
    """Residuals and batched forward-difference Jacobian of one fit."""

    def __init__(self, layout, cells, target):
        self.L, self.c, self.T = layout, cells, target
        self.sw = np.sqrt(cells.weight)[:, None]
        self.scale = float(np.sqrt(np.sum(cells.weight[:, None] * target ** 2) /
                                   max(np.sum(cells.weight), 1e-300) / 3) + 1e-12)
        self.reg_idx = np.concatenate([np.arange(layout.size)[layout.slices[n]]
                                       for n in ("specular_tint", "specular_ior_level")
                                       if n in layout.slices])
        self.reg_to = np.where(np.isin(self.reg_idx, np.arange(layout.size)[
            layout.slices.get("specular_ior_level", slice(0, 0))]), 0.5, 1.0)

    def model(self, X):
        return cell_model(self.L.unpack(X), self.c.wi, self.c.wo)

    def resid_from(self, P, X):
        r = (self.sw * (P - self.T)).reshape(*P.shape[:-2], -1) / self.scale
        reg = REG * (X[..., self.reg_idx] - self.reg_to)
        return np.concatenate([r, reg], axis=-1)

    def fun(self, x):
        return self.resid_from(self.model(x[None]), x[None])[0]

    def jac(self, x):
        n = x.size
        h = np.where(x + 1e-4 <= self.L.hi, 1e-4, -1e-4)
        X = np.concatenate([x[None], x[None] + np.diag(h)])
        R = self.resid_from(self.model(X), X)
        return ((R[1:] - R[0]) / h[:, None]).T.reshape(-1, n)


def _colour_solve(prob, X):
    """Per candidate row of X: the base colour minimising the weighted error (the model is
    linear in Base Color below the F0 clip), clipped to [0, 1]."""
    s = prob.L.slices["base_color"]
    X0, X1 = X.copy(), X.copy()
    X0[:, s], X1[:, s] = 0.0, 1.0
    P = prob.model(np.concatenate([X0, X1]))
    P0, dP = P[:len(X)], P[len(X):] - P[:len(X)]
    w = prob.c.weight[None, :, None]
    b = np.sum(w * dP * (prob.T - P0), 1) / np.maximum(np.sum(w * dP * dP, 1), 1e-300)
    X = X.copy()
    X[:, s] = np.clip(b, 0.0, 1.0)
    return X


def _candidates(layout):
    rows = []
    for metal in (0.0, 1.0):
        for rough in (0.08, 0.2, 0.35, 0.55, 0.8):
            rows.append(layout.pack({"metallic": metal, "roughness": rough}))
    return np.array(rows)


def _solve(prob, x0):
    x0 = np.clip(x0, prob.L.lo, prob.L.hi)
    with single_thread():       # a 9-column SVD per step: BLAS threads only add overhead
        r = least_squares(prob.fun, x0, jac=prob.jac, bounds=(prob.L.lo, prob.L.hi),
                          loss="soft_l1", f_scale=0.5, x_scale="jac", max_nfev=40,
                          xtol=1e-6, ftol=1e-7)
    return r.x, float(np.sum(r.fun[:-prob.reg_idx.size] ** 2))


@dataclass
class BasisFit:
    params: dict                    # Blender socket name -> float or [r, g, b]
    rel_rms: float                  # on all measured cells (conf > CONF_MIN)
    rms: float                      # absolute, f_r in 1/sr
    n_cells: int
    coat_tried: bool = False
    starts: list = field(default_factory=list)
    gain: list = None               # [r, g, b]: the basis was fitted as rho * gain (purity.py)

    def to_json(self):
        out = {"params": self.params, "rel_rms": self.rel_rms, "rms": self.rms,
               "n_cells": self.n_cells, "coat_tried": self.coat_tried}
        if self.gain is not None:
            out["gain"] = [float(g) for g in self.gain]
        return out


def _as_params(layout, x):
    """{socket name: value} of x, periodic inputs wrapped into their period."""
    out = {n: (x[s].tolist() if PARAMS[n][0] == 3 else
               float(np.mod(x[s.start], PERIODIC[n]) if n in PERIODIC else x[s.start]))
           for n, s in layout.slices.items()}
    for n, v in layout.fixed.items():
        out[n] = (np.broadcast_to(np.asarray(v, float), (3,)).tolist() if PARAMS[n][0] == 3
                  else float(v))
    return {n: out[n] for n in PARAMS if n in out}


def _pinned(names, cells, k, x, metal):
    """x (full layout) re-fitted with metallic pinned to `metal` (0 or 1): (layout, x, cost)."""
    full = Layout(names)
    Lp = Layout(names, {"metallic": metal})
    prob = Problem(Lp, cells, cells.rho[k])
    start = Lp.pack({**_as_params(full, x), "metallic": metal})
    start = _colour_solve(prob, start[None])[0]
    xp, cost = _solve(prob, start)
    return Lp, xp, cost


def fit_basis(cells, all_cells, k, anisotropic=False, coat="auto"):
    """Fit basis k on `cells` (fit_cells), measure on `all_cells` (measured_cells).
    coat: 'auto' (if it pays), 'off'."""
    names = BASE + (ANISO if anisotropic else ())
    L = Layout(names)
    prob = Problem(L, cells, cells.rho[k])
    cand = _colour_solve(prob, _candidates(L))
    if anisotropic:     # every candidate also with a moderate anisotropy along and across t
        a = L.slices["anisotropic"].start
        ra = L.slices["anisotropic_rotation"].start
        extra = []
        for rot in (0.0, 0.25):
            c = cand.copy()
            c[:, a], c[:, ra] = 0.5, rot
            extra.append(c)
        cand = np.concatenate([cand] + extra)
    R = prob.resid_from(prob.model(cand), cand)
    order = np.argsort(np.sum(R ** 2, -1))
    # the best start, and the best of the other metallic class
    metal = cand[:, L.slices["metallic"].start] > 0.5
    starts = [order[0]] + [i for i in order if metal[i] != metal[order[0]]][:N_STARTS - 1]
    # Metallic a class first (Section "metallic" of the module docstring): each start
    # pinned to its class (0 or 1), the better class kept; metallic freed only if it pays.
    pinned = [_pinned(names, cells, k, cand[i], 1.0 if metal[i] else 0.0) for i in starts]
    # a metal must pay over a dielectric (a rough metal mimics a diffuse one)
    Lx, x, _ = min(pinned, key=lambda t: t[2] * (1.0 if t[0].fixed["metallic"] < 0.5
                                                 else (1 - METAL_GAIN) ** -2))
    P = cell_model(Lx.unpack(x), all_cells.wi, all_cells.wo, 0)
    err = rel_error(P, all_cells.rho[k], all_cells.weight)
    xf, _ = _solve(prob, L.pack(_as_params(Lx, x)))
    Pf = cell_model(L.unpack(xf), all_cells.wi, all_cells.wo, 0)
    errf = rel_error(Pf, all_cells.rho[k], all_cells.weight)
    if errf[0] <= (1 - METAL_GAIN) * err[0]:
        Lx, x, err = L, xf, errf
    coat_tried = False
    if coat == "auto" and err[0] > COAT_TRY:
        coat_tried = True
        Lc = Layout(names + COAT)
        pc = Problem(Lc, cells, cells.rho[k])
        start = Lc.pack({**_as_params(Lx, x), "coat_weight": 0.5, "coat_roughness": 0.1})
        xc, _ = _solve(pc, start)
        Pc = cell_model(Lc.unpack(xc), all_cells.wi, all_cells.wo, 0)
        errc = rel_error(Pc, all_cells.rho[k], all_cells.weight)
        if errc[0] <= (1 - COAT_GAIN) * err[0]:
            x, Lx, err = xc, Lc, errc
    params = _as_params(Lx, x)
    if params.get("anisotropic", 1.0) < 1e-4:      # an isotropic lobe: no rotation to keep
        params["anisotropic_rotation"] = 0.0
    return BasisFit(params, err[0], err[1], int(all_cells.weight.size), coat_tried)
