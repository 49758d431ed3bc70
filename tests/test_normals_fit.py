"""Section 5 first stage: the batched Ward fit with free frame recovers known normals
and tangents on synthetic observations (embossed height field, rotating tangents)."""

import time

import numpy as np
import pytest

from ist_addon.normals import (Samples, angular_error, fit_ward, lambertian_normals, lm_ward,
                               tangent_error, unflatten)
from ist_addon.normals import synthetic as S
from ist_addon.normals import ward as W


def _scene(H=40, M=300, noise=0.01, seed=0, materials=("paper", "brushed"), saturate=None):
    rng = np.random.default_rng(seed)
    n = S.embossed_normals(H, H, rng=rng)
    t = S.rotating_tangents(n)
    mm = np.zeros((H, H), dtype=int)
    mm[:, H // 2:] = 1
    mats = [S.MATERIALS[m] for m in materials]
    wi, wo = S.gantry_directions(M, rng)
    smp = S.render(n, t, mm, mats, wi, wo, noise=noise, rng=rng, saturate=saturate)
    return smp, n.reshape(-1, 3), t.reshape(-1, 3), mm.reshape(-1), mats


@pytest.fixture(scope="module")
def scene_fit():
    smp, n, t, mm, mats = _scene()
    t0 = time.perf_counter()
    fit = fit_ward(smp)
    print(f"\nfit_ward: {smp.n_texels} texels x {smp.n_images} images in "
          f"{time.perf_counter() - t0:.1f} s")
    return smp, n, t, mm, mats, fit


def test_embossed_normals_are_recovered(scene_fit):
    smp, n, t, mm, mats, fit = scene_fit
    e = np.degrees(angular_error(fit.normal, n))
    n_l, _, _ = lambertian_normals(smp, 0.2, 0.1)
    e_l = np.degrees(angular_error(n_l, n))
    print(f"normal error: Ward fit mean {e.mean():.3f} deg (median {np.median(e):.3f}, "
          f"max {e.max():.2f}); trimmed Lambertian {e_l.mean():.2f} deg")
    tilt = np.degrees(np.arccos(n[:, 2]))
    assert tilt.max() > 20          # the height field really tilts the normals
    assert e.mean() < 1.0           # issue goal: 3 degrees for the whole pipeline
    assert np.percentile(e, 99) < 3.0
    assert e.mean() < 0.5 * e_l.mean()


def test_rotating_tangents_are_recovered_where_anisotropic(scene_fit):
    smp, n, t, mm, mats, fit = scene_fit
    ratio = np.array([m[2] / m[3] for m in mats])[mm]
    aniso = ratio >= 3
    assert aniso.sum() > 100
    te = np.degrees(tangent_error(fit.tangent, t, n))
    print(f"tangent error (mod 180) where alpha_x/alpha_y >= 3: mean {te[aniso].mean():.3f} deg, "
          f"max {te[aniso].max():.2f}")
    assert te[aniso].mean() < 5.0    # issue goal: 10 degrees
    assert np.percentile(te[aniso], 99) < 10.0
    # the tangent field really rotates over the region
    ang = np.degrees(np.arctan2(t[aniso, 1], t[aniso, 0])) % 180
    assert np.ptp(ang) > 150
    # lobe widths and albedos of the anisotropic material
    rd, rs, ax, ay = mats[1]
    np.testing.assert_allclose(np.median(fit.alpha_x[aniso]), ax, rtol=0.05)
    np.testing.assert_allclose(np.median(fit.alpha_y[aniso]), ay, rtol=0.05)
    np.testing.assert_allclose(np.median(fit.rho_s[aniso], axis=0), rs, rtol=0.05)
    np.testing.assert_allclose(np.median(fit.rho_d[aniso], axis=0), rd, rtol=0.1)
    # and of the isotropic one (its tangent is undefined; it is not scored)
    rd, rs, ax, ay = mats[0]
    iso = ~aniso
    np.testing.assert_allclose(np.median(fit.alpha_x[iso]), ax, rtol=0.05)
    np.testing.assert_allclose(np.median(fit.alpha_y[iso]), ay, rtol=0.05)
    np.testing.assert_allclose(np.median(fit.rho_d[iso], axis=0), rd, rtol=0.05)
    assert np.all(fit.alpha_x >= fit.alpha_y)
    theta_n, phi_n, psi = fit.angles
    np.testing.assert_allclose(np.cos(theta_n), fit.normal[:, 2], atol=1e-9)
    np.testing.assert_allclose(np.sin(theta_n) * np.sin(phi_n), fit.normal[:, 1], atol=1e-9)
    # maps come back as images
    nm, tm = fit.maps()
    assert nm.shape == (40, 40, 3) and tm.shape == (40, 40, 3)
    np.testing.assert_allclose(nm.reshape(-1, 3), fit.normal, atol=1e-6)


def test_confidence_zero_samples_are_ignored():
    smp, n, t, mm, mats = _scene(H=16, M=200)
    rng = np.random.default_rng(5)
    drop = rng.random(smp.conf.shape[:2]) < 0.3
    conf = smp.conf.copy()
    conf[drop] = 0
    clean = Samples(wi=smp.wi, wo=smp.wo, I=np.where(conf > 0, smp.I, 0), conf=conf,
                    index=smp.index, shape=smp.shape)
    junk = Samples(wi=smp.wi, wo=smp.wo, I=np.where(conf > 0, smp.I, 1e3), conf=conf,
                   index=smp.index, shape=smp.shape)
    a, b = fit_ward(clean), fit_ward(junk)
    np.testing.assert_allclose(a.frames, b.frames, atol=1e-9)
    np.testing.assert_allclose(a.rho_d, b.rho_d, rtol=1e-9, atol=1e-12)
    e = np.degrees(angular_error(b.normal, n))
    assert e.mean() < 1.5
    # the junk would have wrecked the fit had it been used
    bad = fit_ward(Samples(wi=smp.wi, wo=smp.wo, I=junk.I, conf=np.ones_like(conf),
                           index=smp.index, shape=smp.shape), iterations=10)
    assert np.degrees(angular_error(bad.normal, n)).mean() > 3 * e.mean()


def test_saturated_highlights_are_dropped_and_the_fit_holds():
    smp, n, t, mm, mats = _scene(H=20, M=300, saturate=0.5)
    full, *_ = _scene(H=20, M=300)
    lost = (smp.conf == 0) & (full.conf > 0)
    assert lost.mean() > 0.005
    assert np.all(full.I[lost] >= 0.5) and np.all(smp.I[smp.conf > 0] < 0.5)
    fit = fit_ward(smp)
    e = np.degrees(angular_error(fit.normal, n))
    print(f"with {lost.mean():.1%} samples saturated: mean normal error {e.mean():.3f} deg")
    assert e.mean() < 1.5


def test_attached_shadows_are_modelled():
    """Pure Lambertian, lights down to 80 degrees: plain least squares is biased by
    shadowed samples, the fit (which has max(n.wi, 0)) is not; trimming helps LS."""
    rng = np.random.default_rng(2)
    H = 16
    n = S.embossed_normals(H, H, depth=0.3, rng=rng)
    mm = np.zeros((H, H), dtype=int)
    wi, wo = S.gantry_directions(150, rng, spec_fraction=0.0, max_light=np.radians(80))
    smp = S.render(n, S.rotating_tangents(n), mm, [([0.5, 0.4, 0.3], [0.0, 0.0, 0.0], 0.2, 0.2)],
                   wi, wo)
    n = n.reshape(-1, 3)
    n_ls, rho, ok = lambertian_normals(smp)
    e_ls = np.degrees(angular_error(n_ls, n))
    fit = fit_ward(smp)
    e_fit = np.degrees(angular_error(fit.normal, n))
    print(f"Lambertian scene: LS {e_ls.mean():.3f} deg, Ward fit {e_fit.mean():.4f} deg")
    assert ok.all()
    assert e_ls.max() > 0.5          # shadows bias plain LS where normals tilt
    assert e_fit.max() < 0.05
    np.testing.assert_allclose(fit.rho_d, np.broadcast_to([0.5, 0.4, 0.3], fit.rho_d.shape),
                               rtol=1e-3)
    np.testing.assert_allclose(fit.rho_s, 0.0, atol=1e-3)


def test_lambertian_least_squares_is_exact_without_shadows():
    rng = np.random.default_rng(4)
    H = 12
    n = S.embossed_normals(H, H, depth=0.1, rng=rng)
    tilt = np.degrees(np.arccos(n[..., 2])).max()
    wi, wo = S.gantry_directions(40, rng, spec_fraction=0.0, max_light=np.radians(85 - tilt))
    smp = S.render(n, S.rotating_tangents(n), np.zeros((H, H), dtype=int),
                   [([0.7, 0.5, 0.2], [0.0, 0.0, 0.0], 0.2, 0.2)], wi, wo)
    n_ls, rho, ok = lambertian_normals(smp)
    np.testing.assert_allclose(n_ls, n.reshape(-1, 3), atol=1e-5)
    np.testing.assert_allclose(rho, np.broadcast_to([0.7, 0.5, 0.2], rho.shape), rtol=1e-4)
    n_tr, _, _ = lambertian_normals(smp, 0.25, 0.25)
    np.testing.assert_allclose(n_tr, n.reshape(-1, 3), atol=1e-5)


def test_fit_is_deterministic_and_lm_lowers_every_cost():
    smp, n, t, mm, mats = _scene(H=10, M=150, seed=3)
    a, b = fit_ward(smp), fit_ward(smp)
    assert np.array_equal(a.frames, b.frames) and np.array_equal(a.rho_s, b.rho_s)
    # lm_ward never raises a texel's cost, from a deliberately poor start
    Y, w = smp.gray()
    B0 = W.frames_from(np.tile([0.2, -0.1, 1.0], (smp.n_texels, 1)))
    th0 = np.tile(np.log([0.1, 0.2, 0.2, 0.2]), (smp.n_texels, 1))
    _, _, c0, _, _ = lm_ward(B0, th0, smp.wi, smp.wo, Y, w, iterations=0)
    _, _, c1, it, _ = lm_ward(B0, th0, smp.wi, smp.wo, Y, w, iterations=15)
    assert np.all(c1 <= c0) and np.mean(c1 < 0.5 * c0) > 0.9 and it.max() > 1


def test_per_texel_directions_are_supported():
    """Point lights / perspective cameras give every texel its own directions."""
    smp, n, t, mm, mats = _scene(H=8, M=200, seed=1)
    N, M = smp.n_texels, smp.n_images
    rng = np.random.default_rng(0)
    perm = np.stack([rng.permutation(M) for _ in range(N)])
    wi = np.asarray(smp.wi)[perm]
    wo = np.asarray(smp.wo)[perm]
    per = Samples(wi=wi, wo=wo, I=np.take_along_axis(smp.I, perm[..., None], 1),
                  conf=np.take_along_axis(smp.conf, perm[..., None], 1), index=smp.index,
                  shape=smp.shape)
    assert not per.shared_directions
    a, b = fit_ward(smp), fit_ward(per)
    np.testing.assert_allclose(b.normal, a.normal, atol=1e-4)


def test_unflatten_places_texels():
    s = Samples(wi=np.zeros((1, 3)), wo=np.zeros((1, 3)), I=np.zeros((2, 1, 3)),
                conf=np.zeros((2, 1, 3)), index=np.array([1, 5]), shape=(2, 3))
    img = unflatten(np.array([[1.0, 2, 3], [4, 5, 6]]), s)
    assert img.shape == (2, 3, 3)
    np.testing.assert_array_equal(img[0, 1], [1, 2, 3])
    np.testing.assert_array_equal(img[1, 2], [4, 5, 6])
    assert img.sum() == 21
