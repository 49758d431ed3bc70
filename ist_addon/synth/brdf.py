"""Analytic BRDFs for synthetic captures (ground truth for the factorization tests).

Every function takes directions in the *local* frame (+z normal, +x tangent), wi toward
the light and wo toward the camera, shape (N, 3), and returns f_r of shape (N, 3) RGB
(float64), zero when either direction is at or below the horizon.  Parameters are RGB
triples or scalars.  All lobes are energy-sensible: their directional albedo
integral f_r cos(theta_o) dw_o stays <= the given reflectance (<= 1) for every wi.

A *material* is a dict {"name": str, "lobes": [lobe, ...]} whose f_r is the sum of its
lobes; each lobe is {"type": "lambert"|"ggx"|"ward"|"retro", ...parameters}.  That is
also the layout of truth/materials.json.
"""

import numpy as np

INV_PI = 1.0 / np.pi


def _rgb(x):
    return np.broadcast_to(np.asarray(x, dtype=np.float64), (3,))


def _cos(wi, wo):
    ci = np.asarray(wi, dtype=np.float64)[:, 2]
    co = np.asarray(wo, dtype=np.float64)[:, 2]
    return ci, co, (ci > 0) & (co > 0)


def _half(wi, wo):
    h = np.asarray(wi, dtype=np.float64) + np.asarray(wo, dtype=np.float64)
    n = np.linalg.norm(h, axis=1, keepdims=True)
    return h / np.where(n > 0, n, 1)


def lambert(wi, wo, albedo):
    """Lambertian: f_r = albedo / pi."""
    _, _, ok = _cos(wi, wo)
    return np.where(ok[:, None], _rgb(albedo) * INV_PI, 0.0)


def ggx(wi, wo, alpha, F0):
    """GGX / Trowbridge-Reitz microfacet lobe with Schlick Fresnel and separable Smith G.

    f_r = D(h) F(wi.h) G1(wi) G1(wo) / (4 cos_i cos_o), D = a^2 / (pi ((n.h)^2 (a^2-1)+1)^2),
    F = F0 + (1 - F0)(1 - wi.h)^5, G1(v) = 2 n.v / (n.v + sqrt(a^2 + (1-a^2)(n.v)^2)).
    Energy: the microfacet model without multiple scattering loses energy, never gains.
    """
    a2 = float(alpha) ** 2
    ci, co, ok = _cos(wi, wo)
    h = _half(wi, wo)
    nh = h[:, 2]
    D = a2 / (np.pi * (nh * nh * (a2 - 1) + 1) ** 2)
    vh = np.clip(np.sum(np.asarray(wi, dtype=np.float64) * h, axis=1), 0, 1)
    F = _rgb(F0) + (1 - _rgb(F0)) * ((1 - vh) ** 5)[:, None]

    def G1(c):
        c = np.maximum(c, 1e-9)
        return 2 * c / (c + np.sqrt(a2 + (1 - a2) * c * c))

    denom = 4 * np.maximum(ci, 1e-9) * np.maximum(co, 1e-9)
    val = (D * G1(ci) * G1(co) / denom)[:, None] * F
    return np.where(ok[:, None] & (nh > 0)[:, None], val, 0.0)


def ward(wi, wo, rho_s, alpha_x, alpha_y):
    """Anisotropic Ward lobe (Ward 1992), alpha_x along the tangent (+x).

    f_r = rho_s exp(-((h_x/a_x)^2 + (h_y/a_y)^2) / h_z^2) / (4 pi a_x a_y sqrt(cos_i cos_o)).
    """
    ci, co, ok = _cos(wi, wo)
    h = _half(wi, wo)
    hz = np.maximum(h[:, 2], 1e-9)
    e = -((h[:, 0] / alpha_x) ** 2 + (h[:, 1] / alpha_y) ** 2) / (hz * hz)
    val = np.exp(e) / (4 * np.pi * alpha_x * alpha_y * np.sqrt(np.maximum(ci * co, 1e-18)))
    return np.where(ok[:, None], val[:, None] * _rgb(rho_s), 0.0)


def retro(wi, wo, rho, n):
    """Retro-reflective lobe around wo = wi: f_r = rho (n+1)/(2 pi) max(0, wi.wo)^n.

    Its albedo is <= rho, since integral cos^n(angle to wi) cos(theta_o) dw_o <= 2 pi/(n+1).
    """
    _, _, ok = _cos(wi, wo)
    c = np.clip(np.sum(np.asarray(wi, dtype=np.float64) * np.asarray(wo, dtype=np.float64),
                       axis=1), 0, 1)
    val = (n + 1) / (2 * np.pi) * c ** n
    return np.where(ok[:, None], val[:, None] * _rgb(rho), 0.0)


LOBES = {
    "lambert": (lambert, ("albedo",)),
    "ggx": (ggx, ("alpha", "F0")),
    "ward": (ward, ("rho_s", "alpha_x", "alpha_y")),
    "retro": (retro, ("rho", "n")),
}


def eval_lobe(lobe, wi, wo):
    fn, names = LOBES[lobe["type"]]
    return fn(wi, wo, *(lobe[k] for k in names))


def eval_material(material, wi, wo):
    """f_r (N, 3) of a material dict (sum of its lobes)."""
    out = np.zeros((len(wi), 3))
    for lobe in material["lobes"]:
        out += eval_lobe(lobe, wi, wo)
    return out


def is_isotropic(material):
    return all(l["type"] != "ward" or l["alpha_x"] == l["alpha_y"] for l in material["lobes"])


# A few materials in the spirit of the paper's samples (greeting card, tape, wallpaper).
LIBRARY = {
    "red_paper": {"name": "red_paper", "lobes": [
        {"type": "lambert", "albedo": [0.62, 0.08, 0.07]},
        {"type": "ggx", "alpha": 0.45, "F0": [0.04, 0.04, 0.04]}]},
    "gold_foil": {"name": "gold_foil", "lobes": [
        {"type": "lambert", "albedo": [0.03, 0.025, 0.01]},
        {"type": "ggx", "alpha": 0.12, "F0": [0.92, 0.70, 0.30]}]},
    "green_ink": {"name": "green_ink", "lobes": [
        {"type": "lambert", "albedo": [0.08, 0.35, 0.12]},
        {"type": "ggx", "alpha": 0.25, "F0": [0.05, 0.05, 0.05]}]},
    "white_card": {"name": "white_card", "lobes": [
        {"type": "lambert", "albedo": [0.80, 0.78, 0.74]}]},
    "retro_tape": {"name": "retro_tape", "lobes": [
        {"type": "lambert", "albedo": [0.20, 0.20, 0.22]},
        {"type": "retro", "rho": [0.45, 0.40, 0.10], "n": 40}]},
    "brushed_metal": {"name": "brushed_metal", "lobes": [
        {"type": "lambert", "albedo": [0.03, 0.03, 0.03]},
        {"type": "ward", "rho_s": [0.55, 0.55, 0.58], "alpha_x": 0.08, "alpha_y": 0.30}]},
}
