"""Single-scattering GGX of Cycles (numpy): distribution, Smith masking, the reflection
lobe and the visible-normal map used to integrate the albedo tables.

Follows intern/cycles/kernel/closure/bsdf_microfacet.h: bsdf_aniso_D / bsdf_D (GGX,
Trowbridge-Reitz), bsdf_aniso_lambda (Heitz 2014, eq. 72), bsdf_microfacet_eval
(height-correlated G2 = 1 / (1 + Lambda_i + Lambda_o)), the local frame of
make_orthonormals_tangent, and microfacet_ggx_sample_vndf (Heitz, "Sampling the GGX
Distribution of Visible Normals", JCGT 2018). Vectors are in a local frame: x along the
(rotated) tangent, z the normal. alpha_x, alpha_y broadcast against the batch shape.
"""

import numpy as np


def frame(n, t):
    """(X, Y, Z) of Cycles' make_orthonormals_tangent: Y = normalize(n x t), X = Y x n."""
    Z = n / np.linalg.norm(n, axis=-1, keepdims=True)
    Y = np.cross(Z, t)
    ln = np.linalg.norm(Y, axis=-1, keepdims=True)
    Y = Y / np.where(ln > 0, ln, 1.0)
    X = np.cross(Y, Z)
    return X, Y, Z


def to_local(v, X, Y, Z):
    """v in the frame (X, Y, Z); the frame may carry batch axes of its own (a rotated
    tangent per parameter set) that the three components broadcast to."""
    return np.stack(np.broadcast_arrays(np.sum(v * X, -1), np.sum(v * Y, -1),
                                        np.sum(v * Z, -1)), -1)


def rotate_about(t, n, angle):
    """Rodrigues rotation of t about the unit axis n by angle (right-handed)."""
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    return t * c + np.cross(n, t) * s + n * np.sum(n * t, -1, keepdims=True) * (1 - c)


def lambda_ggx(ax, ay, v):
    """Smith Lambda of GGX for a local direction v (anisotropic form)."""
    z2 = np.maximum(v[..., 2] ** 2, 1e-300)
    a2t2 = ((ax * v[..., 0]) ** 2 + (ay * v[..., 1]) ** 2) / z2
    return 0.5 * (np.sqrt(1.0 + a2t2) - 1.0)


def D_ggx(ax, ay, h):
    """GGX normal distribution D(h) for a local unit half vector h (h.z > 0)."""
    hx, hy, hz = h[..., 0] / ax, h[..., 1] / ay, h[..., 2]
    return 1.0 / (np.pi * ax * ay * (hx * hx + hy * hy + hz * hz) ** 2)


def ggx_reflect(ax, ay, v, l):
    """(D G2 / (4 cos_v), cos_vh, valid) of the GGX reflection lobe for local view v and
    light l: times Fresnel it is f_r cos(theta_l), Cycles' bsdf_microfacet_eval (which
    divides by the view cosine, its wi). valid: both above the surface."""
    h = v + l
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-300)
    cv, cl = v[..., 2], l[..., 2]
    valid = (cv > 0) & (cl > 0)
    cvs = np.where(valid, cv, 1.0)
    lam = lambda_ggx(ax, ay, np.where(valid[..., None], v, [0, 0, 1.0])) + \
        lambda_ggx(ax, ay, np.where(valid[..., None], l, [0, 0, 1.0]))
    val = D_ggx(ax, ay, h) / (4.0 * cvs) / (1.0 + lam)
    return np.where(valid, val, 0.0), np.sum(v * h, -1), valid


def vndf_map(v, ax, ay, u1, u2):
    """Heitz 2018's map of the unit square onto visible normals of GGX seen from local v:
    uniform (u1, u2) give h distributed as D_v(h) = G1(v) max(0, v.h) D(h) / v.z.
    Shapes broadcast; returns (..., 3)."""
    vs = np.stack(np.broadcast_arrays(ax * v[..., 0], ay * v[..., 1], v[..., 2]), -1)
    vs = vs / np.linalg.norm(vs, axis=-1, keepdims=True)
    lensq = vs[..., 0] ** 2 + vs[..., 1] ** 2
    big = lensq > 1e-7
    inv = 1.0 / np.sqrt(np.where(big, lensq, 1.0))
    T1 = np.where(big[..., None],
                  np.stack([-vs[..., 1] * inv, vs[..., 0] * inv, np.zeros_like(lensq)], -1),
                  [1.0, 0.0, 0.0])
    T2 = np.cross(vs, T1)
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    tx, ty = r * np.cos(phi), r * np.sin(phi)
    w = 0.5 * (1.0 + vs[..., 2])
    ty = np.sqrt(np.maximum(1.0 - tx * tx, 0.0)) * (1.0 - w) + ty * w
    tz = np.sqrt(np.maximum(1.0 - tx * tx - ty * ty, 0.0))
    Hs = tx[..., None] * T1 + ty[..., None] * T2 + tz[..., None] * vs
    H = np.stack(np.broadcast_arrays(ax * Hs[..., 0], ay * Hs[..., 1],
                                     np.maximum(Hs[..., 2], 0.0)), -1)
    return H / np.linalg.norm(H, axis=-1, keepdims=True)
