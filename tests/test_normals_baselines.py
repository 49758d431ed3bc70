"""Ward baselines of Figures 16-17: per-texel Ward fits and k-means-clustered Ward fits,
scored by reflectance RMS."""

import numpy as np
import pytest

from ist_addon.normals import synthetic as S
from ist_addon.normals.ward import frames_from
from ist_addon.normals.baselines import (kmeans, model_radiance, rms_of, ward_rms_kmeans,
                                         ward_rms_per_texel)


@pytest.fixture(scope="module")
def three_materials():
    rng = np.random.default_rng(0)
    H = 24
    n = S.embossed_normals(H, H, rng=rng)
    t = S.rotating_tangents(n)
    mm = np.zeros((H, H), dtype=int)
    mm[:, H // 2:] = 2
    mm[: H // 3] = 1
    mats = [S.MATERIALS[k] for k in ("paper", "gloss", "brushed")]
    wi, wo = S.gantry_directions(200, rng)
    smp = S.render(n, t, mm, mats, wi, wo, noise=0.01, rng=rng)
    rms, fit = ward_rms_per_texel(smp)
    truth = frames_from(n.reshape(-1, 3), t.reshape(-1, 3))
    return smp, mm.reshape(-1), mats, rms, fit, truth


def test_per_texel_ward_rms_is_at_the_noise_level(three_materials):
    smp, mm, mats, rms, fit, truth = three_materials
    fr = (smp.I / smp.cos_ref[..., None])[smp.conf > 0]
    rms_signal = float(np.sqrt(np.mean(fr ** 2)))
    print(f"\nper-texel Ward RMS {rms:.4f} (signal RMS {rms_signal:.3f}, 1% noise)")
    assert rms < 0.02 * rms_signal
    # rms_of of the true parameters is the noise floor itself
    true = [np.array([m[i] for m in mats], dtype=np.float64)[mm] for i in range(4)]
    floor, per = rms_of(smp, truth, true[0], true[1], true[2], true[3])
    assert per.shape == (smp.n_texels,)
    assert rms <= floor * 1.01


def test_kmeans_clustered_ward_rms_falls_with_k(three_materials):
    smp, mm, mats, rms, fit, truth = three_materials
    out = {k: ward_rms_kmeans(smp, fit, k, np.random.default_rng(1)) for k in (1, 2, 3, 4)}
    print("Ward + k-means RMS: " + ", ".join(f"k={k}: {c.rms:.4f}" for k, c in out.items())
          + f"; unclustered {rms:.4f}")
    assert out[1].rms > 5 * rms
    assert out[3].rms < 0.5 * out[1].rms
    assert out[3].rms >= rms * 0.999          # sharing parameters cannot beat per-texel fits
    assert out[4].rms <= out[3].rms * 1.01
    # with k = 3 the clusters are the three materials (up to boundary texels)
    lab = out[3].labels
    agree = sum(np.bincount(lab[mm == j]).max() for j in range(3)) / len(mm)
    assert agree > 0.95
    # each cluster's BRDF is close to its material's
    for j in range(3):
        c = np.bincount(lab[mm == j]).argmax()
        np.testing.assert_allclose(out[3].alpha_x[c], mats[j][2], rtol=0.1)
        np.testing.assert_allclose(out[3].rho_d[c], mats[j][0], rtol=0.1, atol=0.01)
    # deterministic for a seed
    again = ward_rms_kmeans(smp, fit, 3, np.random.default_rng(1))
    assert again.rms == out[3].rms and np.array_equal(again.labels, lab)


def test_kmeans_finds_separated_blobs():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [10, 0], [0, 10.0]])
    X = np.concatenate([c + rng.normal(size=(50, 2)) for c in centres])
    labels, found = kmeans(X, 3, np.random.default_rng(7))
    assert sorted(np.bincount(labels)) == [50, 50, 50]
    d = np.linalg.norm(found[:, None] - centres[None], axis=2).min(axis=1)
    assert d.max() < 0.5


def test_model_radiance_is_linear_in_albedos(three_materials):
    smp, mm, mats, rms, fit, truth = three_materials
    sl = slice(0, 10)
    one = model_radiance(smp, sl, fit.frames[sl], fit.rho_d[sl], fit.rho_s[sl],
                         fit.alpha_x[sl], fit.alpha_y[sl])
    two = model_radiance(smp, sl, fit.frames[sl], 2 * fit.rho_d[sl], 2 * fit.rho_s[sl],
                         fit.alpha_x[sl], fit.alpha_y[sl])
    np.testing.assert_allclose(two, 2 * one, rtol=1e-12)
    assert one.shape == (10, smp.n_images, 3)
