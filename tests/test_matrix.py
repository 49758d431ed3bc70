"""Reflectance matrix V and confidence C (Sections 3, 4.4.1, 4.4.2)."""

import json

import numpy as np
import pytest

import ist_addon.capture as capture_mod
from ist_addon.capture import load_capture, read_image
from ist_addon.errors import ISTError
from ist_addon.geometry import observe
from ist_addon.grid import IsoGrid
from ist_addon.imageio import read_pixels
from ist_addon.matrix import (build_matrix, farthest_point, random_texels, select_observations,
                              subsample)
from ist_addon.rusink import to_rusink
from ist_addon.synth import brdf, make_capture


@pytest.fixture(scope="module")
def distant(tmp_path_factory):
    out = make_capture(tmp_path_factory.mktemp("m") / "cap", preset="tiny", n_images=80,
                       size=(20, 16), sample_mask="disk", seed=1)
    return load_capture(out)


@pytest.fixture(scope="module")
def pointlit(tmp_path_factory):
    out = make_capture(tmp_path_factory.mktemp("p") / "cap", preset="tiny", n_images=300,
                       size=12, point_lights=True, seed=2)
    return load_capture(out)


def _truth(cap):
    folder = cap.root / "truth"
    t = json.loads((folder / "materials.json").read_text())
    masks = np.stack([read_pixels(folder / m).rgb[..., 0] for m in t["masks"]])
    return t["materials"], masks


def test_observations_mode_is_default_and_equals_observe(distant):
    M = build_matrix(distant)
    assert M.mode == "observations"
    n = int(distant.mask.sum())
    assert M.V.shape == (n, 3 * distant.n_images) and M.V.dtype == np.float32
    assert M.C.dtype == np.float32
    r, c = np.nonzero(distant.mask)
    assert np.array_equal(M.texels, np.stack([r, c], 1))
    assert np.array_equal(M.channel[:6], [0, 1, 2, 0, 1, 2])
    assert np.array_equal(M.column_cells[:6], [0, 0, 0, 1, 1, 1])
    flat = r * distant.width + c
    for k in (0, 17, 79):
        e = distant.entries[k]
        rgb, valid = read_image(distant, e)
        o = observe(distant, e, rgb, valid)
        assert np.array_equal(M.V[:, 3 * k:3 * k + 3], o.f_r[flat])
        assert np.array_equal(M.C[:, 3 * k:3 * k + 3], o.conf[flat])


def test_observations_match_the_analytic_svbrdf(distant):
    mats, masks = _truth(distant)
    M = build_matrix(distant, rows=np.array([[8, 10], [3, 9]]), columns=[0, 5, 9])
    for j, k in enumerate([0, 5, 9]):
        e = distant.entries[k]
        wi = np.asarray(e.light.vec, float)[None]
        wo = np.asarray(e.view.vec, float)[None]
        for i, (r, c) in enumerate(M.texels):
            f = sum(masks[m][r, c] * brdf.eval_material(mats[m], wi, wo)[0] for m in range(len(mats)))
            assert np.allclose(M.V[i, 3 * j:3 * j + 3], f, rtol=1e-5, atol=1e-7)


def test_subsample_one_pass_spread_columns_and_random_rows(distant, monkeypatch):
    calls = []
    real = capture_mod.read_image
    monkeypatch.setattr(capture_mod, "read_image", lambda cap, e, rows=None: calls.append(
        (e.index, rows)) or real(cap, e, rows=rows))
    prog = []
    sub, full = subsample(distant, n_columns=20, n_rows=30, seed=4,
                          progress=lambda d, t: prog.append((d, t)))
    # one block (320 texels): each image read once, only the rows its texels span
    r = np.nonzero(distant.mask.any(axis=1))[0]
    assert calls == [(k, (r.min(), r.max() + 1)) for k in range(distant.n_images)]
    assert prog == [(1, 1)]
    assert sub.V.shape == (int(distant.mask.sum()), 60)
    assert full.V.shape == (30, 3 * distant.n_images)
    # the specular-most observation is always taken; the spread covers theta_d widely
    th = sub.angles[:, 0]
    all_th = to_rusink(np.array([e.light.vec for e in distant.entries]),
                       np.array([e.view.vec for e in distant.entries]))[0]
    assert th.min() == pytest.approx(all_th.min())
    assert np.ptp(sub.angles[:, 1]) > np.radians(40)
    # consistency: the full rows agree with the subsampled columns at the shared texels
    M = build_matrix(distant, rows=full.texels)
    assert np.array_equal(M.V, full.V) and np.array_equal(M.C, full.C)
    idx = {tuple(t): i for i, t in enumerate(sub.texels)}
    rows = [idx[tuple(t)] for t in full.texels]
    cols = np.concatenate([[3 * k, 3 * k + 1, 3 * k + 2] for k in sub.cells])
    assert np.array_equal(sub.V[rows], full.V[:, cols])
    # deterministic, seeded
    assert np.array_equal(random_texels(distant, 30, 4), full.texels)
    assert not np.array_equal(random_texels(distant, 30, 5), full.texels)
    assert np.array_equal(select_observations(distant, 20), sub.cells)


def test_farthest_point_is_deterministic_and_spreads():
    pts = np.array([[0, 0], [0.1, 0], [1, 1], [1, 0.9], [0, 1]], float)
    sel = farthest_point(pts, 3, start=0)
    assert list(sel) == [0, 2, 4]
    assert list(farthest_point(pts, 10)) == list(farthest_point(pts, 10))


def test_grid_mode_point_lights_against_truth(pointlit):
    assert pointlit.all_distant is False
    mats, masks = _truth(pointlit)
    rows = np.array([[6, 6], [2, 9], [10, 1]])
    M = build_matrix(pointlit, rows=rows)          # auto -> grid, full isotropic grid
    assert M.mode == "grid" and isinstance(M.grid, IsoGrid)
    assert M.V.shape == (3, 3 * 45000)
    hz = M.grid.horizon_ok()
    assert np.all(M.C.reshape(3, -1, 3)[:, ~hz] == 0)
    assert M.dw.shape == (45000,)
    wi, wo = M.grid.centre_dirs()
    T = np.zeros((3, 45000, 3))
    for k, m in enumerate(mats):
        T += masks[k][rows[:, 0], rows[:, 1]][:, None, None] * brdf.eval_material(m, wi, wo)[None]
    T = T.reshape(3, -1)
    sel = (M.C > 0.5) & np.repeat(M.angles[:, 1] <= np.radians(60), 3)[None]
    assert sel.sum() > 500
    err = np.sqrt(np.sum((M.V[sel] - T[sel]) ** 2) / np.sum(T[sel] ** 2))
    assert err < 0.05, err


def test_grid_subsample_streams_selected_cells(pointlit):
    sub, full = subsample(pointlit, n_columns=15, n_rows=4, seed=0)
    assert sub.mode == "grid" and sub.V.shape == (144, 45) and full.V.shape == (4, 135000)
    print(f"\n[grid subsample] confident (C>0.5) fraction {(sub.C > 0.5).mean():.2f}")
    assert len(set(sub.cells.tolist())) == 15
    assert np.all(sub.C >= 0) and np.all(sub.C <= 1)
    # the selected cells are well observed: most texels have confidence there
    assert (sub.C > 0).mean() > 0.5
    # the streamed order-0 values agree with the full push-pull rows where both are confident
    idx = {tuple(t): i for i, t in enumerate(sub.texels)}
    rows = [idx[tuple(t)] for t in full.texels]
    cols = np.concatenate([[3 * k, 3 * k + 1, 3 * k + 2] for k in sub.cells])
    a, b = sub.V[rows], full.V[:, cols]
    both = (sub.C[rows] > 0.7) & (full.C[:, cols] > 0.7)
    assert both.sum() > 10
    assert np.sqrt(np.sum((a[both] - b[both]) ** 2) / np.sum(b[both] ** 2)) < 0.1


def test_refusals(distant, pointlit):
    with pytest.raises(ISTError, match="observations mode"):
        build_matrix(pointlit, mode="observations")
    with pytest.raises(ISTError, match="subsampl"):
        build_matrix(pointlit, mode="grid", max_bytes=10 << 20)
    with pytest.raises(ISTError, match="mode"):
        build_matrix(distant, mode="magic")
    with pytest.raises(ISTError):
        build_matrix(distant, columns=[0, 999])
    with pytest.raises(ISTError):
        build_matrix(distant, rows=np.array([[99, 0]]))


def test_grid_mode_on_request_for_distant_capture(distant):
    M = build_matrix(distant, mode="grid", grid=IsoGrid(20, 10, 5), rows=np.array([[8, 10]]))
    assert M.mode == "grid" and M.V.shape == (1, 3 * 1000)
    assert (M.C > 0).any()
