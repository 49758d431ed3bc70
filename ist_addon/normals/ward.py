"""The generic BRDF of Section 5: an anisotropic Gaussian (Ward 1992) lobe plus a
Lambertian term, evaluated in a per-texel rotated frame, with analytic derivatives.

Section 5 of Lawrence et al. 2006 starts the normal and tangent estimation by fitting
"a generic BRDF with an anisotropic Gaussian specular lobe (i.e., a Ward BRDF) at each
location, with the rotation angles defining the coordinate system as free parameters".

Model of the irradiance-normalized radiance I = pixel / E (docs/capture-format.md, the pixel
model, with the cosine taken from the texel's own normal n):

    I = max(n.wi, 0) * (k_d + k_s * exp(-E) / (4 pi a_x a_y sqrt(cos_i cos_o)))
    E = ((t.h / a_x)^2 + (b.h / a_y)^2) / (n.h)^2,   h = normalize(wi + wo)

with k_d = rho_d / pi and k_s = rho_s (the same lobe as synth/brdf.py `ward`).  The
frame (t, b, n) of a texel is a rotation matrix B (columns t, b, n).  Derivatives are
taken with respect to three small rotation angles about the frame's own axes,
B' = B R_x(d_x) R_y(d_y) R_z(d_z); at zero angles the local coordinates w_l = B^T w move
as d w_l / d d_k = w_l x e_k.  d_x, d_y tilt the normal, d_z (psi) turns the tangent
about it.  Positivity of k_d, k_s, a_x, a_y comes from log-parameters.
"""

import numpy as np

# Floors that keep the model finite at grazing angles (radiance stays continuous).
COS_FLOOR = 1e-3      # cos_i inside the sqrt of the Ward normalization
COS_O_FLOOR = 1e-2    # cos_o: the camera may see a tilted texel almost edge-on
HZ_FLOOR = 1e-3
ALPHA_MIN, ALPHA_MAX = 0.01, 1.0

# Parameter layout of the per-texel vector (besides the frame).
P_KD, P_KS, P_AX, P_AY = 0, 1, 2, 3
N_SHAPE = 4          # log k_d, log k_s, log a_x, log a_y
N_PARAMS = 3 + N_SHAPE


def local(B, w):
    """World directions w ((M,3) shared or (N,M,3) per texel) in the frames B (N,3,3),
    in the dtype of w."""
    B = B.astype(w.dtype, copy=False)
    # batched matmul: 30x faster than the equivalent einsum on (N,M,3) per-texel data
    return np.matmul(w[None] if w.ndim == 2 else w, B)


def half_vectors(wi, wo):
    """normalize(wi + wo), float64 (cast the result for bulk use)."""
    h = np.asarray(wi, dtype=np.float64) + np.asarray(wo, dtype=np.float64)
    n = np.linalg.norm(h, axis=-1, keepdims=True)
    return h / np.where(n > 0, n, 1.0)


def ward_radiance(wi_l, wo_l, h_l, theta, jacobian=False):
    """I (N,M) of the model above from local directions (N,M,3) and log-parameters
    theta (N,4) = (log k_d, log k_s, log a_x, log a_y); with jacobian=True also
    dI/d(d_x, d_y, d_z, log k_d, log k_s, log a_x, log a_y) as (N,7,M).  Section 5.
    Computed in the dtype of wi_l (float32 for bulk data)."""
    dt = wi_l.dtype
    ex_th = np.exp(np.asarray(theta, dtype=np.float64))
    kd, ks = ex_th[:, P_KD:P_KD + 1].astype(dt), ex_th[:, P_KS:P_KS + 1].astype(dt)
    ax, ay = ex_th[:, P_AX:P_AX + 1], ex_th[:, P_AY:P_AY + 1]
    norm = (1.0 / (4 * np.pi * ax * ay)).astype(dt)
    iax2, iay2 = (1.0 / (ax * ax)).astype(dt), (1.0 / (ay * ay)).astype(dt)
    ci, co = wi_l[..., 2], wo_l[..., 2]
    hx, hy, hz = h_l[..., 0], h_l[..., 1], h_l[..., 2]
    ci_p = np.maximum(ci, 0)
    ci_f = np.maximum(ci, dt.type(COS_FLOOR))
    co_f = np.maximum(co, dt.type(COS_O_FLOOR))
    hz_f = np.maximum(hz, dt.type(HZ_FLOOR))
    ihz2 = 1 / (hz_f * hz_f)
    ex = hx * hx
    ex *= ihz2
    ey = hy * hy
    ey *= ihz2
    ex *= iax2
    ey *= iay2
    E = ex + ey
    S = np.exp(-np.minimum(E, dt.type(80.0)))
    S *= norm
    S /= np.sqrt(ci_f * co_f)
    spec = ci_p * ks
    spec *= S
    I = ci_p * kd
    I += spec
    if not jacobian:
        return I
    N, M = I.shape
    J = np.empty((N, N_PARAMS, M), dtype=dt)       # parameter-major: contiguous rows
    # coefficients of d(cos_i), d(cos_o), d(h_x), d(h_y), d(h_z) in dI
    cci = np.where(ci > 0, kd + ks * S, 0) - 0.5 * spec * (ci > COS_FLOOR) / ci_f
    cco = -0.5 * spec * (co > COS_O_FLOOR) / co_f
    qx = (-2 * iax2) * spec * ihz2 * hx
    qy = (-2 * iay2) * spec * ihz2 * hy
    qz = 2 * spec * E * (hz > HZ_FLOOR) / hz_f
    # d(local vector)/d angle_k = w x e_k:
    #   k=x: d cos = -w_y, dhx = 0,    dhy = h_z,  dhz = -h_y
    #   k=y: d cos =  w_x, dhx = -h_z, dhy = 0,    dhz = h_x
    #   k=z: d cos = 0,    dhx = h_y,  dhy = -h_x, dhz = 0
    J[:, 0] = qy * hz - qz * hy - cci * wi_l[..., 1] - cco * wo_l[..., 1]
    J[:, 1] = qz * hx - qx * hz + cci * wi_l[..., 0] + cco * wo_l[..., 0]
    J[:, 2] = qx * hy - qy * hx
    J[:, 3 + P_KD] = I - spec
    J[:, 3 + P_KS] = spec
    J[:, 3 + P_AX] = -qx * hx - spec
    J[:, 3 + P_AY] = -qy * hy - spec
    return I, J


def rotate_frames(B, d):
    """B (N,3,3) times R_x(d_x) R_y(d_y) R_z(d_z), d (N,3) radians; re-orthonormalized."""
    cx, sx = np.cos(d[:, 0]), np.sin(d[:, 0])
    cy, sy = np.cos(d[:, 1]), np.sin(d[:, 1])
    cz, sz = np.cos(d[:, 2]), np.sin(d[:, 2])
    one, zero = np.ones_like(cx), np.zeros_like(cx)
    Rx = np.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).reshape(-1, 3, 3)
    Ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(-1, 3, 3)
    Rz = np.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).reshape(-1, 3, 3)
    out = B @ Rx @ Ry @ Rz
    return orthonormalize(out)


def orthonormalize(B):
    """Closest-looking right-handed frame: keep n (column 2), Gram-Schmidt t, b = n x t."""
    n = B[..., 2]
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    t = B[..., 0] - np.sum(B[..., 0] * n, axis=-1, keepdims=True) * n
    tn = np.linalg.norm(t, axis=-1, keepdims=True)
    bad = tn[..., 0] < 1e-9
    if np.any(bad):
        t[bad] = _any_perp(n[bad])
        tn[bad] = 1.0
    t = t / tn
    return np.stack([t, np.cross(n, t), n], axis=-1)


def _any_perp(n):
    helper = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, n)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def frames_from(normal, tangent=None):
    """Frames B (N,3,3) with columns (t, n x t, n) from normals and optional tangents
    (projected onto the tangent plane; an arbitrary perpendicular where missing)."""
    n = np.asarray(normal, dtype=np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    if tangent is None:
        t = _any_perp(n)
    else:
        t = np.broadcast_to(np.asarray(tangent, dtype=np.float64), n.shape).copy()
    B = np.stack([t, np.cross(n, t), n], axis=-1)
    return orthonormalize(B)


def frame_angles(B):
    """(theta_n, phi_n, psi) of frames B: normal polar/azimuth angle relative to +z, and
    the tangent's angle about the normal from the reference tangent obtained by turning
    +x along the great circle from +z to n (radians)."""
    n, t = B[..., 2], B[..., 0]
    theta_n = np.arccos(np.clip(n[..., 2], -1, 1))
    phi_n = np.arctan2(n[..., 1], n[..., 0])
    t_ref = reference_tangent(n)
    b_ref = np.cross(n, t_ref)
    psi = np.arctan2(np.sum(t * b_ref, -1), np.sum(t * t_ref, -1))
    return theta_n, phi_n, psi


def reference_tangent(n):
    """+x carried to the tangent plane of n by the rotation taking +z to n (minimal
    rotation; the reference for tangent angles)."""
    n = np.asarray(n, dtype=np.float64)
    k = np.cross([0.0, 0.0, 1.0], n)                 # axis * sin
    c = n[..., 2]
    x = np.array([1.0, 0.0, 0.0])
    # Rodrigues with axis k/|k|, cos c: R x = c x + (k x x) + k (k.x) / (1 + c)
    kx = np.cross(k, x)
    t = c[..., None] * x + kx + k * (k[..., 0] / np.maximum(1 + c, 1e-12))[..., None]
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


def ward_brdf(wi_l, wo_l, rho_d, rho_s, alpha_x, alpha_y):
    """f_r (..., C) of the Ward + Lambert BRDF in local coordinates (..., 3); rho_d,
    rho_s (..., C) broadcast; zero below the horizon. Same lobe as synth/brdf.py."""
    ci, co = wi_l[..., 2], wo_l[..., 2]
    h = half_vectors(wi_l, wo_l)
    hz = np.maximum(h[..., 2], HZ_FLOOR)
    ax, ay = np.asarray(alpha_x), np.asarray(alpha_y)
    E = ((h[..., 0] / ax) ** 2 + (h[..., 1] / ay) ** 2) / (hz * hz)
    spec = np.exp(-np.minimum(E, 700.0)) / (
        4 * np.pi * ax * ay * np.sqrt(np.maximum(ci, COS_FLOOR) * np.maximum(co, COS_O_FLOOR)))
    f = np.asarray(rho_d) / np.pi + np.asarray(rho_s) * spec[..., None]
    return np.where((ci > 0)[..., None], f, 0.0)
