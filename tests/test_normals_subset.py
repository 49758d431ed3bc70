"""Issue 16, paper scale: the Ward fit's per-texel subsets of observations (normals/subset.py),
the fit from a subset polished on every observation, and the block-wise texel_frames
(alternate.frames_block)."""

import numpy as np
import pytest

from ist_addon.alternate import frame_fit, frames_block, texel_frames
from ist_addon.blocks import row_blocks
from ist_addon.capture import load_capture
from ist_addon.normals import angular_error, fit_ward, lambertian_normals
from ist_addon.normals import synthetic as S
from ist_addon.normals import ward as W
from ist_addon.normals.subset import select, spread_images
from ist_addon.progress import as_progress
from ist_addon.synth import make_capture


def _scene(H=12, M=400, seed=0):
    rng = np.random.default_rng(seed)
    n = S.embossed_normals(H, H, rng=rng)
    t = S.rotating_tangents(n)
    wi, wo = S.gantry_directions(M, rng)
    smp = S.render(n, t, np.zeros((H, H), int), [S.MATERIALS["paper"]], wi, wo, noise=0.01, rng=rng)
    return smp, n.reshape(-1, 3)


def test_spread_images_are_distinct_deterministic_and_start_near_normal_incidence():
    wi, wo = S.gantry_directions(300, np.random.default_rng(3))
    a = spread_images(wi, wo, 40)
    assert len(a) == 40 == len(set(a.tolist())) and np.array_equal(a, spread_images(wi, wo, 40))
    assert int(np.argmax(wi[:, 2] + wo[:, 2])) in a
    assert np.array_equal(spread_images(wi, wo, 1000), np.arange(300))     # at most M


def test_select_keeps_the_spread_and_the_images_nearest_the_mirror_configuration():
    smp, n = _scene()
    Y, w = smp.gray()
    n_l, rho_l, _ = lambertian_normals(smp, 0.1, 0.1)
    spread = spread_images(smp.wi, smp.wo, 24)
    idx = select(Y, w, smp.wi, smp.wo, n_l, 0.8 * rho_l.mean(axis=1) / np.pi, spread, 16, 4)
    assert idx.shape == (smp.n_texels, 44)
    assert np.all(np.diff(idx, axis=1) > 0)                   # sorted, no image twice
    assert all(np.isin(spread, r).all() for r in idx)
    h = W.half_vectors(smp.wi, smp.wo)
    cos_h = np.where(w > 0, n_l @ h.T, -2)
    for p in range(0, smp.n_texels, 17):                      # the 16 nearest are in
        assert np.isin(np.argsort(-cos_h[p])[:16], idx[p]).all()


def test_a_fit_from_a_subset_polished_on_every_observation_matches_the_full_fit():
    smp, n = _scene()
    full = fit_ward(smp)
    Y, w = smp.gray()
    n_l, rho_l, _ = lambertian_normals(smp, 0.1, 0.1)
    idx = select(Y, w, smp.wi, smp.wo, n_l, 0.8 * rho_l.mean(axis=1) / np.pi,
                 spread_images(smp.wi, smp.wo, 24), 16, 4)
    sub = fit_ward(smp, subset=idx, lambert=(n_l, rho_l), iterations=30, polish_iterations=12)
    unpolished = fit_ward(smp, subset=idx, lambert=(n_l, rho_l), iterations=30, polish_iterations=0)
    e_full, e_sub, e_raw = (np.degrees(angular_error(f.normal, n)).mean() for f in (full, sub, unpolished))
    assert e_sub < 1.1 * e_full + 0.02, (e_sub, e_full)
    assert e_sub < e_raw, (e_sub, e_raw)                      # the polish is what keeps it


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return load_capture(make_capture(tmp_path_factory.mktemp("sub") / "cap", preset="demo", size=12,
                                     n_images=96, normals=True, fmt="exr-half", seed=4))


def test_texel_frames_do_not_depend_on_the_blocks(capture):
    how = frame_fit(capture)
    assert how.spread is not None                      # 96 images > the 88 of a subset
    n, t, obs = texel_frames(capture, as_progress(None))
    parts = [frames_block(b, how) for b in row_blocks(capture.mask, 60)]
    assert len(parts) > 1
    n_b = np.concatenate([p[0] for p in parts])
    # per texel the same arithmetic; only BLAS's summation order follows the batch size
    e = np.degrees(angular_error(n.reshape(-1, 3)[obs.index].astype(float), n_b.astype(float)))
    assert e.max() < 0.01, e.max()
    assert np.array_equal(obs.Y, np.concatenate([p[2].Y for p in parts]))
    assert obs.image.shape == (obs.index.size, 88) and obs.Y.shape == obs.image.shape
