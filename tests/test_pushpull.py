"""Push-pull resampling onto the angular grids (Section 4.4.1)."""

import numpy as np
import pytest

from ist_addon.grid import AnisoGrid, IsoGrid
from ist_addon.pushpull import (KeptTaps, centre_preweight, preweight, push_pull, resample, splat,
                               splat_into, tap_offsets)
from ist_addon.synth import brdf
from ist_addon.synth.plan import hemisphere_plan


def _relrms(est, truth):
    return float(np.sqrt(np.sum((est - truth) ** 2) / np.sum(truth ** 2)))


MATERIALS = {
    "metal GGX a=0.2 F0=0.9 + Lambert": [
        {"type": "lambert", "albedo": [0.5, 0.3, 0.2]},
        {"type": "ggx", "alpha": 0.2, "F0": [0.9, 0.7, 0.4]}],
    "dielectric GGX a=0.45 F0=0.04 + Lambert": [
        {"type": "lambert", "albedo": [0.5, 0.3, 0.2]},
        {"type": "ggx", "alpha": 0.45, "F0": [0.04, 0.04, 0.04]}],
    "dielectric GGX a=0.2 F0=0.04 + Lambert": [
        {"type": "lambert", "albedo": [0.5, 0.3, 0.2]},
        {"type": "ggx", "alpha": 0.2, "F0": [0.04, 0.04, 0.04]}],
    "Lambert": [{"type": "lambert", "albedo": [0.5, 0.3, 0.2]}],
}


@pytest.mark.parametrize("name", sorted(MATERIALS))
def test_resampling_accuracy_against_analytic_brdf(name, capsys):
    """4,000 scattered samples (45% near the mirror direction, 15% near back-scatter,
    like a gantry capture) of GGX + Lambert, push-pull onto the 100x30x15 grid; cells
    with confidence > 0.5 compared with the analytic value at the cell centres.

    Gate: relative RMS (sqrt(sum err^2 / sum truth^2)) < 2% over *all* those cells,
    and over those with theta_d <= 60 deg; > 3000 of the 45,000 cells confident.
    """
    mat = {"lobes": MATERIALS[name]}
    g = IsoGrid()
    rng = np.random.default_rng(0)
    wi, wo = hemisphere_plan(4000, rng)
    f = brdf.eval_material(mat, wi, wo)
    V, C = resample(g, wi, wo, f, np.ones_like(f))
    cwi, cwo = g.centre_dirs()
    truth = brdf.eval_material(mat, cwi, cwo)
    m = C[0, :, 0] > 0.5
    _, td, _ = g.centres()
    lim = m & (td <= np.radians(60))
    r_lim = _relrms(V[0][lim], truth[lim])
    r_all = _relrms(V[0][m], truth[m])
    per_cell = float(np.sqrt(np.mean(((V[0][m] - truth[m]) / truth[m]) ** 2)))
    with capsys.disabled():
        print(f"\n[resampling accuracy] {name}: {int(m.sum())} cells conf>0.5; relative RMS "
              f"{100 * r_lim:.2f}% (theta_d<=60, {int(lim.sum())} cells), "
              f"{100 * r_all:.2f}% (all), per-cell relative RMS {100 * per_cell:.2f}%")
    assert m.sum() > 3000
    assert r_lim < 0.02
    assert r_all < 0.02


def test_preweighting_and_model_choice():
    """f = c / cos^2(theta_d) (flat g) and f = c (flat f_r) are both reproduced in the
    confident cells: each cell keeps the model whose slope fit has the smaller residual."""
    g = IsoGrid()
    wi, wo = hemisphere_plan(4000, np.random.default_rng(6))
    cwi, cwo = g.centre_dirs()
    # g-model only: constant 0.7%; with the choice 0.17%.  Flat g: exact.
    for fun, tol in ((lambda a, b: np.ones(len(a)), 0.004),
                     (lambda a, b: 0.5 / preweight(a, b), 1e-5)):
        f = np.repeat(fun(wi, wo)[:, None], 3, axis=1)
        V, C = resample(g, wi, wo, f, np.ones_like(f))
        truth = np.repeat(fun(cwi, cwo)[:, None], 3, axis=1)
        m = C[0, :, 0] > 0.5
        assert m.sum() > 3000
        assert _relrms(V[0][m], truth[m]) < tol
    # the pre-weight is cos^2(theta_d) of the Rusinkiewicz angles
    from ist_addon.rusink import to_rusink
    assert np.allclose(preweight(wi, wo), np.cos(to_rusink(wi, wo)[2]) ** 2)
    _, td, _ = g.centres()
    assert np.allclose(centre_preweight(g), np.cos(td) ** 2)


def test_constant_function_is_reproduced_everywhere_and_holes_are_filled():
    g = IsoGrid(20, 10, 6)
    rng = np.random.default_rng(1)
    wi, wo = hemisphere_plan(300, rng)
    f = np.tile([0.2, 0.4, 0.6], (300, 1))
    V, C = resample(g, wi, wo, f, np.ones_like(f))
    assert np.allclose(V, [0.2, 0.4, 0.6], atol=1e-5)        # pulled into every cell
    assert (C == 0).any() and (C == 1).any()
    assert C.min() >= 0 and C.max() <= 1


def test_confidence_normalization_and_horizon():
    g = IsoGrid(10, 6, 4)
    th, td, pd = g.centres()
    cwi, cwo = g.centre_dirs()
    ok = g.horizon_ok()
    k = int(np.nonzero(ok)[0][5])
    # one exact sample at a cell centre: weight 1 -> confidence 1 (w_full = 1)
    V, C = resample(g, cwi[k:k + 1], cwo[k:k + 1], np.ones((1, 3)), np.ones((1, 3)))
    assert C[0, k, 0] == pytest.approx(1.0)
    # w_full = 4: the same sample gives 1/4
    V, C = resample(g, cwi[k:k + 1], cwo[k:k + 1], np.ones((1, 3)), np.ones((1, 3)), w_full=4)
    assert C[0, k, 0] == pytest.approx(0.25)
    # below-horizon cells always get confidence 0 even when splatted into
    wi, wo = hemisphere_plan(2000, np.random.default_rng(2))
    V, C = resample(g, wi, wo, np.ones((2000, 3)), np.ones((2000, 3)))
    assert np.all(C[0, ~ok] == 0)
    # a zero-confidence (saturated) sample contributes nothing
    V, C = resample(g, cwi[k:k + 1], cwo[k:k + 1], np.ones((1, 3)), np.zeros((1, 3)))
    assert np.all(C == 0) and np.all(V == 0)


def test_first_order_splat_interpolates_a_linear_function():
    """Samples around a cell of a function linear in the cell coordinates: order 1 gets
    the centre value (up to the ridge), order 0 is biased by the uneven sampling."""
    shape = (9, 9, 9)
    rng = np.random.default_rng(3)
    x = np.array([4.0, 4.0, 4.0]) + rng.uniform(-0.2, 0.9, (40, 3))   # mostly on one side
    f = (1.0 + 0.3 * (x[:, 0] - 4) + 0.2 * (x[:, 1] - 4))[:, None]
    W, V1 = splat(x, f, np.ones_like(f), shape, (False,) * 3, order=1, ridge=1e-4)
    _, V0 = splat(x, f, np.ones_like(f), shape, (False,) * 3, order=0)
    c = np.ravel_multi_index((4, 4, 4), shape)
    assert V1[0, c, 0] == pytest.approx(1.0, abs=2e-3)
    assert abs(V0[0, c, 0] - 1.0) > 0.05


def test_vectorized_across_texels_equals_one_at_a_time():
    g = IsoGrid(16, 8, 5)
    rng = np.random.default_rng(4)
    n, T = 500, 3
    wi, wo = hemisphere_plan(n * T, rng)
    f = rng.uniform(0.1, 1.0, (n * T, 3))
    tex = np.repeat(np.arange(T), n)
    V, C = resample(g, wi, wo, f, np.ones_like(f), tex=tex, n_tex=T)
    for t in range(T):
        s = slice(t * n, (t + 1) * n)
        v1, c1 = resample(g, wi[s], wo[s], f[s], np.ones((n, 3)))
        assert np.allclose(V[t], v1[0], atol=1e-6) and np.allclose(C[t], c1[0])


def test_streaming_splat_into_chosen_cells_is_the_order_0_splat():
    """splat_into (matrix.py's column accumulator) over a subset of cells gives splat's
    order-0 weight and value there, and the samples may come in several calls."""
    shape, T = (9, 7, 6), 3
    rng = np.random.default_rng(8)
    n = 600
    x = rng.uniform(0.6, [7.4, 5.4, 4.4], (n, 3))          # away from the phi_d seam
    f = rng.uniform(0.1, 1.0, (n, 3)).astype(np.float32)
    c = rng.uniform(0.2, 1.0, (n, 3)).astype(np.float32)
    pre = rng.uniform(0.5, 1.0, n).astype(np.float32)
    tex = rng.integers(0, T, n)
    periodic = (False, False, True)
    W, V = splat(x, f * pre[:, None], c, shape, periodic, tex=tex, n_tex=T, order=0)
    cols = np.ravel_multi_index(np.array([(1, 1, 1), (4, 3, 2), (7, 5, 4), (2, 4, 3), (6, 1, 4)]).T,
                                shape)
    lut = -np.ones(int(np.prod(shape)), np.int64)
    lut[cols] = np.arange(len(cols))
    Ws, WVs = np.zeros((T, len(cols), 3), np.float32), np.zeros((T, len(cols), 3), np.float32)
    splat_into(Ws, WVs, x, f, c, shape, periodic, lut, tex, pre=pre)
    assert Ws.min() > 0
    np.testing.assert_allclose(Ws, W[:, cols], rtol=1e-5)
    np.testing.assert_allclose(WVs / Ws, V[:, cols], rtol=1e-5)
    W2, WV2 = np.zeros_like(Ws), np.zeros_like(WVs)
    for part in (slice(0, 250), slice(250, n)):
        splat_into(W2, WV2, x[part], f[part], c[part], shape, periodic, lut, tex[part],
                   pre=pre[part])
    np.testing.assert_allclose(W2, Ws, rtol=1e-6)        # the same taps, summed in another order
    np.testing.assert_allclose(WV2, WVs, rtol=1e-6)
    with pytest.raises(ValueError, match="C-contiguous"):
        splat_into(Ws[:, ::2], WVs[:, ::2], x, f, c, shape, periodic, lut, tex)


def _splat_into_every_tap(W, WV, x, f, c, shape, periodic, lut, rows, pre, sigma=0.5):
    """The reference for splat_into: every tap of every sample, tap by tap (the loop before
    the kept-cell lookup), np.add.at in sample order within a tap."""
    strides = np.array([int(np.prod(shape[a + 1:])) for a in range(len(shape))])
    base = np.rint(x).astype(np.int64)
    for off in tap_offsets(len(shape), 1):
        k = base + off
        inside = np.ones(len(k), bool)
        for a in range(len(shape)):
            if periodic[a]:
                k[:, a] %= shape[a]
            else:
                inside &= (k[:, a] >= 0) & (k[:, a] < shape[a])
        idx = np.nonzero(inside)[0]
        col = lut[k[idx] @ strides]
        hit = idx[col >= 0]
        g = np.exp(-np.sum((k[hit] - x[hit]) ** 2, axis=1) / (2 * sigma * sigma))
        tgt = rows[hit] * W.shape[1] + col[col >= 0]
        w = (g[:, None] * c[hit]).astype(np.float32)
        np.add.at(W.reshape(-1, 3), tgt, w)
        np.add.at(WV.reshape(-1, 3), tgt, w * f[hit] * pre[hit, None])


@pytest.mark.parametrize("shape,periodic", [((10, 7, 6), (False, False, True)),
                                            ((6, 5, 4, 6), (False, False, False, True))])
def test_splat_into_visits_only_kept_taps_bit_for_bit(shape, periodic):
    """splat_into looks up the taps on kept cells (KeptTaps) instead of trying every tap
    of every sample: the same float32 sums in the same order, bit for bit, with samples
    past the grid edges, on ties (half cells), across the periodic seam, kept cells on the
    edges and the seam, and non-finite coordinates (a NaN on the periodic axis alone goes
    through the tap-by-tap path); one KeptTaps serves a stream of calls."""
    rng = np.random.default_rng(11)
    n, T = 3000, 4
    x = rng.uniform(-2.6, np.array(shape) + 1.6, (n, len(shape)))
    x[::7] = np.round(x[::7] * 2) / 2
    x[5, -1], x[6, 0], x[7], x[8, -1] = np.nan, np.inf, np.nan, 1e300
    f = rng.uniform(0.1, 1.0, (n, 3)).astype(np.float32)
    c = (rng.uniform(0, 1, (n, 3)) * (rng.uniform(size=(n, 1)) < 0.9)).astype(np.float32)
    pre = rng.uniform(0.5, 1.0, n).astype(np.float32)
    rows = rng.integers(0, T, n)
    edge = np.zeros(len(shape), int)
    edge[-1] = shape[-1] - 1                               # on the seam, at the lower edges
    with np.errstate(invalid="ignore"):                    # where a NaN's periodic tap lands
        nan_cell = np.array([2] * (len(shape) - 1)
                            + [int(np.array([np.nan]).astype(np.int64)[0] % shape[-1])])
    x[9, :-1], x[9, -1] = nan_cell[:-1], np.nan
    cells = np.concatenate([rng.choice(int(np.prod(shape)), 6, replace=False),
                            [np.ravel_multi_index(edge, shape), int(np.prod(shape)) - 1,
                             np.ravel_multi_index(nan_cell, shape)]])
    lut = -np.ones(int(np.prod(shape)), np.int64)
    lut[np.unique(cells)] = rng.permutation(len(np.unique(cells)))
    m = int(lut.max()) + 1
    Wr, WVr = np.zeros((T, m, 3), np.float32), np.zeros((T, m, 3), np.float32)
    Ws, WVs = np.zeros_like(Wr), np.zeros_like(WVr)
    taps = KeptTaps(lut, shape, periodic)
    for part in (slice(0, 1000), slice(1000, n)):
        with np.errstate(invalid="ignore"):
            _splat_into_every_tap(Wr, WVr, x[part], f[part], c[part], shape, periodic, lut,
                                  rows[part], pre[part])
            splat_into(Ws, WVs, x[part], f[part], c[part], shape, periodic, lut, rows[part],
                       pre=pre[part], taps=taps)
    assert np.isnan(Wr).any() and np.count_nonzero(Wr > 0) > 20    # both paths taken
    assert np.array_equal(Ws.view(np.uint32), Wr.view(np.uint32))
    assert np.array_equal(WVs.view(np.uint32), WVr.view(np.uint32))
    with pytest.raises(ValueError, match="another grid"):
        splat_into(Ws, WVs, x, f, c, shape[:-1] + (shape[-1] + 1,), periodic, lut, rows,
                   taps=taps)


def test_periodic_phi_d_wraps():
    shape = (3, 3, 6)
    x = np.array([[1.0, 1.0, 5.4]])       # near the upper edge of phi_d
    W, _ = splat(x, np.ones((1, 1)), np.ones((1, 1)), shape, (False, False, True), order=0)
    W = W.reshape(shape)
    assert W[1, 1, 0] > 0                 # wrapped to the first phi_d cell
    W2, _ = splat(x, np.ones((1, 1)), np.ones((1, 1)), shape, (False, False, False), order=0)
    assert W2.reshape(shape)[1, 1, 0] == 0


def test_push_pull_pyramid_on_anisotropic_grid():
    """Paper's anisotropic grid (64x64 parabolic map x 30 x 15), Ward lobe, 4,000 samples."""
    g = AnisoGrid()
    rng = np.random.default_rng(5)
    wi, wo = hemisphere_plan(4000, rng)
    mat = {"lobes": [{"type": "lambert", "albedo": [0.4, 0.4, 0.4]},
                     {"type": "ward", "rho_s": [0.3, 0.3, 0.3], "alpha_x": 0.3, "alpha_y": 0.5}]}
    f = brdf.eval_material(mat, wi, wo)
    V, C = resample(g, wi, wo, f, np.ones_like(f))
    assert V.shape == (1, g.n_cells, 3)
    assert np.all(np.isfinite(V)) and V.min() >= 0
    cwi, cwo = g.centre_dirs()
    truth = brdf.eval_material(mat, cwi, cwo)
    m = C[0, :, 0] > 0.5
    _, _, td, _ = g.centres()
    lim = m & (td <= np.radians(60))
    assert m.sum() > 3000
    assert _relrms(V[0][lim], truth[lim]) < 0.02
    assert _relrms(V[0][m], truth[m]) < 0.02


def test_push_pull_without_any_sample_is_zero():
    W = np.zeros((2, 60, 3))
    V, C = push_pull(W, W, (5, 4, 3))
    assert np.all(V == 0) and np.all(C == 0)
