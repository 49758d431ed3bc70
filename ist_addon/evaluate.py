"""Numpy evaluation of a shade tree (Sections 3 and 5): leaves -> basis BRDFs -> radiance.

Leaves are piecewise multilinear in their axes (the same model Blender's RGB Curves use
with VECTOR handles), held at the end values, periodic on phi axes. HSV leaves are
converted to RGB after interpolation, as Combine Color (HSV) does in the node tree.
"""

from functools import lru_cache
from types import MappingProxyType

import numpy as np

from .rusink import fold_phi_d, to_frame, to_rusink
from .tree import AXES


def _axis_weights(x, grid, period):
    """Indices i0, i1 and weight of i1 for linear interpolation of samples `grid` at x."""
    n = grid.size
    if period is not None and n > 1:
        x = np.mod(x - grid[0], period) + grid[0]
    i1 = np.clip(np.searchsorted(grid, x, side="right"), 1, n - 1) if n > 1 else np.zeros(x.shape, int)
    i0 = np.maximum(i1 - 1, 0)
    if n == 1:
        return i0, i0, np.zeros(x.shape)
    x0, x1 = grid[i0], grid[i1]
    t = np.clip((x - x0) / np.where(x1 > x0, x1 - x0, 1.0), 0.0, 1.0)
    if period is not None:
        # Between the last sample and the first one again, one period later.
        wrap = x > grid[-1]
        gap = grid[0] + period - grid[-1]
        t = np.where(wrap, (x - grid[-1]) / gap, t)
        i0 = np.where(wrap, n - 1, i0)
        i1 = np.where(wrap, 0, i1)
    return i0, i1, t


def interp1(x, grid, values, period=None):
    """values (n, ...) sampled at the increasing grid (n,), at x (m,): piecewise linear
    along axis 0, held at the ends or wrapping over `period`, as eval_leaf on one axis."""
    values = np.asarray(values, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        i0, i1, t = _axis_weights(np.asarray(x, dtype=np.float64),
                                  np.asarray(grid, dtype=np.float64), period)
    shape = (-1,) + (1,) * (values.ndim - 1)
    return values[i0] * (1 - t).reshape(shape) + values[i1] * t.reshape(shape)


def hsv_to_rgb(hsv):
    """HSV (..., 3), hue in [0, 1) -> RGB, as Blender's Combine Color (HSV)."""
    h, s, v = np.moveaxis(np.asarray(hsv, dtype=np.float64), -1, 0)
    h6 = np.mod(h, 1.0) * 6.0
    i = np.floor(h6).astype(int) % 6
    f = h6 - np.floor(h6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    choices = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    out = np.zeros(h.shape + (3,))
    for k, (r, g, b) in enumerate(choices):
        m = i == k
        out[m] = np.stack([r[m], g[m], b[m]], axis=-1)
    return out


def rgb_to_hsv(rgb):
    """RGB (..., 3) -> HSV with hue in [0, 1), the inverse of hsv_to_rgb."""
    rgb = np.asarray(rgb, dtype=np.float64)
    r, g, b = np.moveaxis(rgb, -1, 0)
    v = rgb.max(axis=-1)
    c = v - rgb.min(axis=-1)
    s = np.where(v > 0, c / np.where(v > 0, v, 1), 0.0)
    cz = np.where(c > 0, c, 1)
    h = np.where(v == r, (g - b) / cz, np.where(v == g, 2 + (b - r) / cz, 4 + (r - g) / cz))
    h = np.where(c > 0, np.mod(h / 6.0, 1.0), 0.0)
    return np.stack([h, s, v], axis=-1)


def eval_leaf(leaf, coords):
    """Evaluate a Leaf at coords {axis name: array}; returns (..., channels) in RGB."""
    per_axis = [_axis_weights(np.asarray(coords[ax], dtype=np.float64), g, AXES[ax])
                for ax, g in zip(leaf.axes, leaf.coords)]
    shape = np.broadcast_shapes(*(w[2].shape for w in per_axis))
    out = np.zeros(shape + (leaf.channels,))
    d = len(per_axis)
    for corner in range(1 << d):
        idx, wt = [], np.ones(shape)
        for a, (i0, i1, t) in enumerate(per_axis):
            hi = (corner >> a) & 1
            idx.append(np.broadcast_to(i1 if hi else i0, shape))
            wt = wt * (t if hi else 1.0 - t)
        out += wt[..., None] * leaf.values[tuple(idx)]
    if leaf.space == "hsv":
        out = hsv_to_rgb(out)
    return out


def half_diff_coords(wi, wo):
    """Every coordinate a leaf may ask for, from local-frame (wi, wo)."""
    theta_h, phi_h, theta_d, phi_d = to_rusink(wi, wo)
    h = wi + wo
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-12)
    denom = 1.0 + np.maximum(h[..., 2], 0.0)
    return {"theta_h": theta_h, "phi_h": phi_h, "theta_d": theta_d,
            "phi_d": fold_phi_d(phi_d), "para_u": h[..., 0] / denom, "para_v": h[..., 1] / denom}


@lru_cache(maxsize=4)
def centre_coords(grid):
    """half_diff_coords at a grid's cell centres (grid.centre_dirs), computed once per grid
    and read-only: energy and retabulation ask for them per basis."""
    coords = half_diff_coords(*grid.centre_dirs())
    for a in coords.values():
        a.flags.writeable = False
    return MappingProxyType(coords)


def eval_basis(basis, coords, use_tabular=False):
    """rho_t at coords: the tabular leaf, or the sum over terms of the product of leaves."""
    if use_tabular or not basis.terms:
        return eval_leaf(basis.tabular, coords)
    total = 0.0
    for term in basis.terms:
        prod = 1.0
        for leaf in term.leaves:
            prod = prod * eval_leaf(leaf, coords)
        total = total + prod
    return total


def eval_svbrdf(tree, wi, wo, texels=None, use_tabular=False):
    """f_r for texels (N,) flat indices (all when None) at local/sample-frame wi, wo (N, 3).

    With normal/tangent maps in the tree (Tree 3), wi and wo are taken into each
    texel's frame first. Returns (N, 3) RGB.
    """
    H, W = tree.shape
    flat_w = tree.weights.reshape(tree.n_terms, H * W, -1)
    if texels is None:
        texels = np.arange(H * W)
    wi = np.asarray(wi, dtype=np.float64)
    wo = np.asarray(wo, dtype=np.float64)
    if tree.normals is not None:
        n = tree.normals.reshape(-1, 3)[texels]
        t = (tree.tangents.reshape(-1, 3)[texels] if tree.tangents is not None
             else np.broadcast_to([1.0, 0.0, 0.0], n.shape))
        wi, wo = to_frame(wi, n, t), to_frame(wo, n, t)
    coords = half_diff_coords(wi, wo)
    below = (wi[..., 2] <= 0) | (wo[..., 2] <= 0)
    f = np.zeros(wi.shape[:-1] + (3,))
    for t_idx, basis in enumerate(tree.bases):
        rho = eval_basis(basis, coords, use_tabular)
        f += flat_w[t_idx, texels] * rho
    f[below] = 0.0
    return np.maximum(f, 0.0)
