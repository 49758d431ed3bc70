"""Rusinkiewicz coordinates and the angular grids (PAPER_NOTES Sections 3, 4.3.1, 4.4.2)."""

import numpy as np
import pytest

from ist_addon.grid import AnisoGrid, IsoGrid, make_grid
from ist_addon.rusink import (fold_phi_d, frame_axes, from_rusink, in_frame, to_frame, to_rusink,
                              unwarp_theta_h, warp_theta_h)
from ist_addon.errors import ISTError


def _hemi(n, rng):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 1e-3
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_round_trip_directions_to_angles_and_back():
    rng = np.random.default_rng(1)
    wi, wo = _hemi(5000, rng), _hemi(5000, rng)
    th, ph, td, pd = to_rusink(wi, wo)
    wi2, wo2 = from_rusink(th, ph, td, pd)
    assert np.abs(wi2 - wi).max() < 1e-9
    assert np.abs(wo2 - wo).max() < 1e-9
    assert th.min() >= 0 and th.max() <= np.pi / 2 + 1e-12
    assert td.max() <= np.pi / 2 + 1e-12


def test_round_trip_angles_to_directions_and_back():
    rng = np.random.default_rng(2)
    th = rng.uniform(0.01, 1.5, 3000)
    ph = rng.uniform(-3.1, 3.1, 3000)
    td = rng.uniform(0.01, 1.5, 3000)
    pd = rng.uniform(-3.1, 3.1, 3000)
    back = to_rusink(*from_rusink(th, ph, td, pd))
    for a, b in zip((th, ph, td, pd), back):
        assert np.abs(np.angle(np.exp(1j * (a - b)))).max() < 1e-9


def test_known_configurations():
    # mirror configuration: h = normal, theta_h = 0 and theta_d = theta_i
    t = 0.6
    wi = np.array([[np.sin(t), 0, np.cos(t)]])
    wo = np.array([[-np.sin(t), 0, np.cos(t)]])
    th, ph, td, pd = to_rusink(wi, wo)
    assert th[0] == pytest.approx(0, abs=1e-12) and td[0] == pytest.approx(t)
    # retro-reflection: wi = wo, theta_d = 0, theta_h = theta_i
    th, ph, td, pd = to_rusink(wi, wi)
    assert th[0] == pytest.approx(t) and td[0] == pytest.approx(0, abs=1e-7)


def test_reciprocity_turns_phi_d_by_pi_and_the_fold_merges_them():
    rng = np.random.default_rng(3)
    wi, wo = _hemi(1000, rng), _hemi(1000, rng)
    a = to_rusink(wi, wo)
    b = to_rusink(wo, wi)
    assert np.allclose(a[0], b[0]) and np.allclose(a[2], b[2])
    assert np.allclose(np.cos(a[3] - b[3]), -1, atol=1e-9)
    fa, fb = fold_phi_d(a[3]), fold_phi_d(b[3])
    d = np.abs(fa - fb)
    assert np.all(np.minimum(d, np.pi - d) < 1e-9)
    assert fa.min() >= 0 and fa.max() < np.pi
    ga, gb = IsoGrid().coords(wi, wo), IsoGrid().coords(wo, wi)
    assert np.allclose(np.rint(ga[:, :2]), np.rint(gb[:, :2]))


def test_warp_is_dense_near_the_specular_peak():
    u = np.linspace(0, 1, 101)
    th = unwarp_theta_h(u)
    assert np.allclose(warp_theta_h(th), u)
    widths = np.diff(th)
    assert widths[0] < widths[-1] / 50            # first cell far narrower than the last
    assert th[-1] == pytest.approx(np.pi / 2)


def test_to_frame_identity_and_rotation():
    v = np.array([[0.3, 0.4, np.sqrt(1 - 0.25)]])
    assert np.allclose(to_frame(v, [0, 0, 1], [1, 0, 0]), v)
    # tangent along +y: x-component becomes the old y
    out = to_frame(v, [0, 0, 1], [0, 1, 0])
    assert np.allclose(out[0], [0.4, -0.3, v[0, 2]])


def test_frames_and_angles_are_the_plain_formulas_bit_for_bit():
    """in_frame / to_frame (three dot products on frames made once, matrix.py's grid pass)
    and to_rusink (column-wise) give the bits of the plain numpy formulas: np.sum dot
    products (signed zeros included), np.linalg.norm, the rotations of the docstring."""
    rng = np.random.default_rng(4)
    v = rng.normal(size=(3000, 3)).astype(np.float32)
    n, t = rng.normal(size=(3000, 3)), rng.normal(size=(3000, 3))
    v[:5], n[:5], t[:5] = -0.0, [0, 0, 1], [1, 0, 0]
    nn = n / np.linalg.norm(n, axis=-1, keepdims=True)
    tt = t - np.sum(t * nn, axis=-1, keepdims=True) * nn
    tt /= np.linalg.norm(tt, axis=-1, keepdims=True)
    ref = np.stack([np.sum(v * a, axis=-1) for a in (tt, np.cross(nn, tt), nn)], axis=-1)
    assert np.array_equal(to_frame(v, n, t).view(np.int64), ref.view(np.int64))
    assert np.array_equal(in_frame(v, frame_axes(n, t)).view(np.int64), ref.view(np.int64))
    wi, wo = _hemi(3000, rng), _hemi(3000, rng)
    wo[:3], wo[3:6] = -wi[:3], wi[3:6]                      # no half vector; backscatter
    s = np.linalg.norm(wi + wo, axis=-1, keepdims=True)
    h = np.where(s < 1e-12, [0.0, 0.0, 1.0], (wi + wo) / np.where(s > 0, s, 1))
    th, ph = np.arccos(np.clip(h[:, 2], -1, 1)), np.arctan2(h[:, 1], h[:, 0])
    x1 = np.cos(ph) * wi[:, 0] + np.sin(ph) * wi[:, 1]
    y1 = -np.sin(ph) * wi[:, 0] + np.cos(ph) * wi[:, 1]
    dx = np.cos(th) * x1 - np.sin(th) * wi[:, 2]
    dz = np.sin(th) * x1 + np.cos(th) * wi[:, 2]
    ref = (th, ph, np.arccos(np.clip(dz, -1, 1)), np.arctan2(y1, dx))
    for a, b in zip(to_rusink(wi, wo), ref):
        assert np.array_equal(a.view(np.int64), b.view(np.int64))


def test_iso_grid_shape_centres_horizon():
    g = IsoGrid()
    assert g.shape == (100, 30, 15) and g.n_cells == 45000
    th, td, pd = g.centres()
    assert th.shape == (45000,) and pd.max() < np.pi
    # the centre of each cell maps to integer coordinates
    x = g.coords_rusink(th, td, pd)
    assert np.allclose(x, np.rint(x), atol=1e-9)
    ok = g.horizon_ok()
    wi, wo = g.centre_dirs()
    assert np.all((wi[ok, 2] > 0) & (wo[ok, 2] > 0))
    assert np.all((wi[~ok, 2] <= 0) | (wo[~ok, 2] <= 0))
    assert 0.5 < ok.mean() < 0.95


@pytest.mark.parametrize("grid", [IsoGrid(), IsoGrid(40, 12, 6), AnisoGrid(16, 10, 6)])
def test_dw_lambertian_albedo_is_one(grid):
    """sum_c f_c dw_c = 1 for f = 1/pi (Section 4.3.1 normalization, grid.py docstring)."""
    dw = grid.dw()
    assert dw.shape == (grid.n_cells,) and np.all(dw >= 0)
    assert np.sum(dw / np.pi) == pytest.approx(1.0, rel=5e-3)


def test_dw_matches_monte_carlo_cell_measure():
    """dw of a few cells against a Monte Carlo estimate over uniform (wi, wo) pairs."""
    g = IsoGrid(10, 6, 3)
    rng = np.random.default_rng(4)
    n = 600_000
    wi, wo = _hemi(n, rng), _hemi(n, rng)
    # uniform hemisphere sampling: pdf 1/(2 pi) each
    wi = rng.normal(size=(n, 3)); wi[:, 2] = np.abs(wi[:, 2]); wi /= np.linalg.norm(wi, axis=1)[:, None]
    wo = rng.normal(size=(n, 3)); wo[:, 2] = np.abs(wo[:, 2]); wo /= np.linalg.norm(wo, axis=1)[:, None]
    k = np.rint(g.coords(wi, wo)).astype(int)
    k = np.clip(k, 0, np.array(g.shape) - 1)
    flat = np.ravel_multi_index(k.T, g.shape)
    est = np.bincount(flat, weights=wi[:, 2] * wo[:, 2], minlength=g.n_cells) * (2 * np.pi) ** 2 / n / np.pi
    dw = g.dw()
    big = dw > dw.max() * 0.3
    assert np.allclose(est[big], dw[big], rtol=0.1)


def test_aniso_grid_coords_and_horizon():
    g = AnisoGrid()
    assert g.shape == (64, 64, 30, 15)
    rng = np.random.default_rng(5)
    wi, wo = _hemi(100, rng), _hemi(100, rng)
    x = g.coords(wi, wo)
    r2 = ((x[:, 0] + 0.5) / 32 - 1) ** 2 + ((x[:, 1] + 0.5) / 32 - 1) ** 2
    assert np.all(r2 <= 1 + 1e-9)
    ok = g.horizon_ok()
    assert ok.sum() > 0 and not ok.all()


def test_make_grid_names():
    assert isinstance(make_grid("isotropic"), IsoGrid)
    assert isinstance(make_grid("aniso"), AnisoGrid)
    with pytest.raises(ISTError):
        make_grid("spherical")


def test_from_rusink_cosines_are_from_rusinks_z_components_bit_for_bit():
    from ist_addon.rusink import from_rusink_cosines
    rng = np.random.default_rng(11)
    th, td, pd = rng.uniform(0, 1.6, 20000), rng.uniform(0, 1.6, 20000), rng.uniform(-3.2, 3.2, 20000)
    wi, wo = from_rusink(th, 0.0, td, pd)
    ci, co = from_rusink_cosines(th, td, pd)
    assert np.array_equal(wi[:, 2], ci) and np.array_equal(wo[:, 2], co)
    # broadcast axes give the floats of their meshgrid (grid._iso_dw relies on it)
    TH, TD, PD = th[:40, None, None], td[None, :30, None], pd[None, None, :15]
    c_b = from_rusink_cosines(TH, TD, PD)
    c_m = from_rusink_cosines(*np.broadcast_arrays(TH, TD, PD))
    assert all(np.array_equal(a, b) for a, b in zip(c_b, c_m))
