"""The 1D level's split of g(theta_d, phi_d) (levels.split_d, Section 4.3.2's 1D curves):
s_0(theta_d) + s_1(theta_d) r(phi_d), which reproduces a g whose phi_d dependence fades
at small theta_d (where every phi_d is the same direction pair), and is never further
from g than the plain product s(theta_d) r(phi_d)."""

import numpy as np

from ist_addon.levels import curves_d, fade_d, fill_g, rank1, split_d


def _g():
    td = (np.arange(30) + 0.5) / 30 * np.pi / 2
    pd = (np.arange(15) + 0.5) / 15 * np.pi
    s0 = np.stack([0.3 + 0.1 * np.cos(td), 0.2 + 0.0 * td, 0.1 + 0.05 * td], -1)   # (30, 3)
    s1 = np.sin(td)[:, None] ** 2 * np.array([0.5, 0.4, 0.3])
    r = 0.2 + 0.8 * np.cos(pd / 2) ** 2
    return s0[:, None, :] + s1[:, None, :] * r[None, :, None], s0, s1, r


def _err(g, gc, approx):
    return float(np.sqrt(np.sum(gc ** 2 * (approx - g) ** 2) / np.sum(gc ** 2 * g ** 2)))


def test_split_recovers_a_phi_d_free_part_and_beats_the_product():
    g, s0, s1, r = _g()
    gc = np.ones_like(g)
    a0, a1, ar = split_d(g, gc, seed=0)
    assert ar.max() == 1.0 and (a0 >= 0).all() and (a1 >= 0).all() and (ar >= 0).all()
    split = a0[:, None, :] + a1[:, None, :] * ar[None, :, None]
    s, rr = rank1(g, gc, 0)
    prod = s[:, None, :] * rr[None, :, None]
    e_split, e_prod = _err(g, gc, split), _err(g, gc, prod)
    print(f"\n[split_d] relative weighted error: split {e_split:.2e}, product {e_prod:.2e}")
    assert e_split < 1e-3 < e_prod
    # at theta_d -> 0 the split varies little with phi_d, as g does; the product cannot
    assert np.ptp(split[0], axis=0).max() < 0.1 * np.ptp(prod[0], axis=0).max()


def test_split_is_never_worse_than_the_product_under_partial_confidence():
    rng = np.random.default_rng(3)
    g = _g()[0] * (1 + 0.05 * rng.standard_normal((30, 15, 3)))
    gc = np.where(rng.random(g.shape) < 0.4, rng.random(g.shape), 0.0)
    a0, a1, ar = split_d(g, gc, seed=0)
    s, rr = rank1(g, gc, 0)
    e_split = _err(g, gc, a0[:, None, :] + a1[:, None, :] * ar[None, :, None])
    assert e_split <= _err(g, gc, s[:, None, :] * rr[None, :, None]) + 1e-12


def _fade_g():
    td = (np.arange(30) + 0.5) / 30 * np.pi / 2
    pd = (np.arange(15) + 0.5) / 15 * np.pi
    s = np.stack([0.4 + 0.2 * np.cos(td), 0.3 + 0.1 * td, 0.2 + 0.0 * td], -1)
    r = 0.3 + 1.4 * np.cos(pd / 2) ** 2
    x = np.cos(td)[:, None] ** 2 + np.sin(td)[:, None] ** 2 * r[None]
    return s[:, None, :] * x[..., None], td


def _model(s0, s1, r):
    return s0[:, None, :] + s1[:, None, :] * r[None, :, None]


def test_fade_recovers_a_fading_g_and_its_start_is_never_better():
    g, td = _fade_g()
    a0, a1, ar = fade_d(g, np.ones_like(g), td, seed=0)
    assert ar.max() == 1.0 and (a0 >= 0).all() and (a1 >= 0).all()
    e = _err(g, np.ones_like(g), _model(a0, a1, ar))
    print(f"\n[fade_d] exact fade recovered to {e:.2e}")
    assert e < 1e-4
    # tied curves: s_0 / cos^2 = s_1 / (sin^2 max r), one s
    ratio = a1 / (a0 * np.tan(td)[:, None] ** 2)       # max r, the same at every theta_d
    np.testing.assert_allclose(ratio, ratio[0, 0], rtol=1e-9)
    rng = np.random.default_rng(5)
    gn = g * (1 + 0.05 * rng.standard_normal(g.shape))
    gc = np.where(rng.random(g.shape) < 0.4, rng.random(g.shape), 0.0)
    s, r = rank1(gn, gc, 0)
    x = np.cos(td)[:, None] ** 2 + np.sin(td)[:, None] ** 2 * r[None, :]     # (theta_d, phi_d)
    start = s[:, None, :] * x[..., None]
    assert _err(gn, gc, _model(*fade_d(gn, gc, td, seed=0))) <= _err(gn, gc, start) + 1e-12


def test_curves_choose_the_free_split_on_dense_data_and_the_fade_on_sparse_noisy_data():
    g, s0, s1, r = _g()                       # a free split, no fade: dense, exact data
    td = (np.arange(30) + 0.5) / 30 * np.pi / 2
    dense = curves_d(g, np.ones_like(g), td, seed=0)
    got = _model(*dense[:3])
    assert _err(g, np.ones_like(g), got) < 1e-3 and not dense.faded
    # a fading g seen through few, noisy cells: the free split's two curves per theta_d
    # follow the noise; the cross-validated choice keeps the fade, closer to the truth
    g, td = _fade_g()
    rng = np.random.default_rng(7)
    gn = g * (1 + 0.1 * rng.standard_normal(g.shape))
    gc = np.where(rng.random(g.shape[:2])[..., None] < 0.3, 1.0, 0.0) * np.ones_like(g)
    ones = np.ones_like(g)
    sparse = curves_d(gn, gc, td, seed=0)
    assert sparse.faded
    chosen = _err(g, ones, _model(*sparse[:3]))
    free = _err(g, ones, _model(*split_d(gn, gc, seed=0)))
    fade = _err(g, ones, _model(*fade_d(gn, gc, td, seed=0)))
    print(f"\n[curves_d] sparse noisy fade: against the truth, chosen {chosen:.3f}, "
          f"free split {free:.3f}, fade {fade:.3f}")
    # the fade, with its few weakly seen theta_d rows filled from their neighbours (fill_weak)
    assert abs(chosen - fade) < 0.02 * fade and chosen < 0.7 * free


def test_curve_rows_without_data_follow_their_neighbours():
    """A theta_d row whose g cells have no weight is interpolated (fill_weak), not left at
    whatever the fit gave it; fully weighted rows keep the fit."""
    g, td = _fade_g()
    gc = np.ones_like(g)
    gc[10:13] = 0.0                          # three rows unseen
    s0, s1, r, _ = curves_d(g, gc, td, seed=0)
    full = _model(*curves_d(g, np.ones_like(g), td, seed=0)[:3])
    got = _model(s0, s1, r)
    assert _err(g, np.ones_like(g), got) < 0.02
    rows = np.abs(got[10:13] - g[10:13]).max() / g[10:13].max()
    print(f"\n[fill_weak] unseen theta_d rows: max error {rows:.3f} of g")
    assert rows < 0.05
    np.testing.assert_allclose(got[:8], full[:8], rtol=0.05)


def test_g_cells_seen_only_far_from_the_lobe_take_their_neighbours():
    """rho = g_0 + f_1 g_1: a g_1 cell whose data lie where f_1 ~ 0 is filled from its
    neighbours (fill_g); g_0 is re-solved there, and well-seen cells are unchanged."""
    n_h, n_d, n_p = 20, 6, 4
    f1 = np.linspace(1.0, 0.0, n_h) ** 4
    g0 = np.full((n_d, n_p, 3), 0.1)
    g1 = np.full((n_d, n_p, 3), 2.0)
    Rho = (g0.reshape(1, -1) + f1[:, None] * g1.reshape(1, -1))
    Cw = np.ones_like(Rho)
    weak = np.zeros((n_d, n_p, 3), bool)
    weak[3, 2] = True                         # seen only at the last three theta_h
    Cw[:-3, weak.ravel()] = 0.0
    g = np.stack([g0.ravel(), g1.ravel()]).astype(float)
    g[1, weak.ravel()] = 40.0                 # what a fit makes of a cell it barely sees
    g[0, weak.ravel()] = 0.0
    out = fill_g(Rho, Cw, np.stack([np.ones(n_h), f1]), g, (n_d, n_p))
    np.testing.assert_allclose(out[:, ~weak.ravel()], g[:, ~weak.ravel()], rtol=1e-6)
    np.testing.assert_allclose(out[1, weak.ravel()], 2.0, rtol=0.02)
    np.testing.assert_allclose(out[0, weak.ravel()], 0.1, rtol=0.05)
