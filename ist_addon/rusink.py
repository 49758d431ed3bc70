"""Rusinkiewicz half/difference coordinates (Lawrence et al. 2006, Sections 3 and 4.4.2).

The paper reparameterizes every BRDF by the half vector w_h = normalize(w_i + w_o) and
the difference vector w_d, which is w_i expressed in a frame where w_h is the pole
(Rusinkiewicz 1998).  All functions here work in the *local* frame of a texel: +z is
the normal, +x the tangent, +y = z cross x.  They are vectorized over any leading shape
(`wi`, `wo` of shape (..., 3)) and return float64 unless given float32.

    theta_h, phi_h : polar and azimuth angle of w_h
    theta_d, phi_d : polar and azimuth angle of w_d = R_y(-theta_h) R_z(-phi_h) w_i

Reciprocity: swapping w_i and w_o leaves w_h unchanged and rotates w_d by pi about the
pole, i.e. (theta_d, phi_d) -> (theta_d, phi_d + pi).  That is why the grids fold phi_d
into [0, pi) (see `fold_phi_d` and grid.py).

The theta_h axis of the isotropic grid is warped (`warp_theta_h` / `unwarp_theta_h`):
theta_h = (pi/2) * u**2 with u uniform in [0, 1] (the MERL BRDF database warp,
Matusik et al. 2003).  Specular lobes are narrow in theta_h and live near theta_h = 0;
with the warp the cell width d theta_h = pi u du grows linearly from zero, so a grid of
100 cells has its first ten cells inside theta_h < 0.9 degrees and still reaches
90 degrees, i.e. it resolves a sharp highlight without spending cells on the smooth
far tail.  The inverse u = sqrt(2 theta_h / pi) is monotone and has a closed form,
which keeps splatting (grid.py) exact.
"""

import numpy as np

HALF_PI = np.pi / 2


def _normalize(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1)


def to_rusink(wi, wo):
    """(wi, wo) unit vectors toward light and camera -> (theta_h, phi_h, theta_d, phi_d).

    phi_h in (-pi, pi], phi_d in (-pi, pi] (unfolded; use fold_phi_d for the grids).
    Inputs need not be above the horizon; theta_h is then > pi/2.
    """
    wi = np.asarray(wi)
    wo = np.asarray(wo)
    dt = np.float32 if (wi.dtype == np.float32 and wo.dtype == np.float32) else np.float64
    wi = wi.astype(np.float64, copy=False)
    wo = wo.astype(np.float64, copy=False)
    ix, iy, iz = wi[..., 0], wi[..., 1], wi[..., 2]
    sx, sy, sz = ix + wo[..., 0], iy + wo[..., 1], iz + wo[..., 2]
    n = sx * sx                                 # |wi + wo|, as np.linalg.norm sums it
    n += sy * sy
    n += sz * sz
    n = np.sqrt(n)
    d = np.where(n > 0, n, 1)
    hx, hy, hz = sx / d, sy / d, sz / d
    # wi == -wo (exactly opposite) has no half vector; take the normal, theta_d = pi/2.
    degenerate = n < 1e-12
    if np.any(degenerate):
        hx, hy, hz = (np.where(degenerate, c, a) for a, c in ((hx, 0.0), (hy, 0.0), (hz, 1.0)))
    theta_h = np.arccos(np.clip(hz, -1.0, 1.0))
    phi_h = np.arctan2(hy, hx)
    # d = R_y(-theta_h) R_z(-phi_h) wi
    cp, sp = np.cos(phi_h), np.sin(phi_h)
    x1 = cp * ix
    x1 += sp * iy
    y1 = -sp * ix
    y1 += cp * iy
    ct, st = np.cos(theta_h), np.sin(theta_h)
    dx = ct * x1
    dx -= st * iz
    dz = st * x1
    dz += ct * iz
    theta_d = np.arccos(np.clip(dz, -1.0, 1.0))
    phi_d = np.arctan2(y1, dx)
    return tuple(a.astype(dt, copy=False) for a in (theta_h, phi_h, theta_d, phi_d))


def from_rusink(theta_h, phi_h, theta_d, phi_d):
    """Inverse of to_rusink: -> (wi, wo), each (..., 3) float64 unit vectors.

    w_h = (sin th cos ph, sin th sin ph, cos th); w_i = R_z(phi_h) R_y(theta_h) w_d;
    w_o = 2 (w_i . w_h) w_h - w_i (mirror of w_i about w_h).
    """
    theta_h, phi_h, theta_d, phi_d = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (theta_h, phi_h, theta_d, phi_d)))
    sd = np.sin(theta_d)
    dx, dy, dz = sd * np.cos(phi_d), sd * np.sin(phi_d), np.cos(theta_d)
    ct, st = np.cos(theta_h), np.sin(theta_h)
    x1 = ct * dx + st * dz
    z1 = -st * dx + ct * dz
    y1 = dy
    cp, sp = np.cos(phi_h), np.sin(phi_h)
    wi = np.stack([cp * x1 - sp * y1, sp * x1 + cp * y1, z1], axis=-1)
    h = np.stack([st * cp, st * sp, ct], axis=-1)
    wo = 2.0 * np.sum(wi * h, axis=-1, keepdims=True) * h - wi
    return wi, wo


def from_rusink_cosines(theta_h, theta_d, phi_d):
    """The z components (cos theta_i, cos theta_o) of from_rusink at phi_h = 0, the same
    floats without the vectors (grid.py integrates them over millions of sub-cells)."""
    sd = np.sin(theta_d)
    dx, dz = sd * np.cos(phi_d), np.cos(theta_d)
    ct, st = np.cos(theta_h), np.sin(theta_h)
    x1 = ct * dx + st * dz
    z1 = -st * dx + ct * dz
    return z1, 2.0 * (x1 * st + z1 * ct) * ct - z1


def fold_phi_d(phi_d):
    """Fold phi_d into [0, pi): phi_d and phi_d + pi are one cell by reciprocity."""
    return np.mod(phi_d, np.pi)


def warp_theta_h(theta_h):
    """theta_h -> u in [0, 1] with theta_h = (pi/2) u^2 (MERL warp; see module docstring)."""
    return np.sqrt(np.clip(np.asarray(theta_h) / HALF_PI, 0.0, None))


def unwarp_theta_h(u):
    """u in [0, 1] -> theta_h = (pi/2) u^2."""
    u = np.asarray(u)
    return HALF_PI * u * u


def frame_axes(normal, tangent):
    """The orthonormal frame (t, b = n x t, n), each (..., 3) float64, of normals and
    tangents (broadcast): n normalized, t Gram-Schmidt orthogonalized to n (to_frame's)."""
    n = _normalize(np.asarray(normal, dtype=np.float64))
    t = np.asarray(tangent, dtype=np.float64)
    t = _normalize(t - np.sum(t * n, axis=-1, keepdims=True) * n)
    return t, np.cross(n, t), n


def _dot(v, a):
    """sum(v * a, axis=-1) bit for bit (add.reduce starts from +0: `+ 0.0` keeps that for
    -0), without the reduction's per-call cost."""
    d = v[..., 0] * a[..., 0]
    d += v[..., 1] * a[..., 1]
    d += v[..., 2] * a[..., 2]
    d += 0.0
    return d


def in_frame(v, axes):
    """Directions v (..., 3) in the frame `axes` = (t, b, n) of frame_axes (broadcast):
    (v.t, v.b, v.n) float64, stored component by component (each contiguous, which the
    column-wise arithmetic of to_rusink and preweight reads fastest)."""
    v = np.moveaxis(np.moveaxis(np.asarray(v), -1, 0).astype(np.float64, order="C"), 0, -1)
    shape = np.broadcast_shapes(v.shape, *(np.shape(a) for a in axes))
    out = np.empty((3,) + shape[:-1])
    for i, a in enumerate(axes):
        out[i] = _dot(v, a)
    return np.moveaxis(out, 0, -1)


def to_frame(v, normal, tangent):
    """Express world-frame directions v (..., 3) in the frame (t, b = n x t, n).

    normal and tangent broadcast against v; tangent is Gram-Schmidt orthogonalized to n.
    """
    return np.ascontiguousarray(in_frame(v, frame_axes(normal, tangent)))
