"""Pooled-sample weights (ist_addon/pooled.py; issue 15, section 1) and the tangent fill.

A material whose tangent turns is one basis only in each texel's own frame, and each
texel sees it at its own rotated cells. Synthetic samples: 2 materials (a round diffuse
lobe, and a narrow lobe along the local tangent, which turns by 180 degrees over the
texels), soft masks, shared distant directions.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from ist_addon import pooled
from ist_addon.grid import AnisoGrid
from ist_addon.normals.tangent_fill import fill_tangents

GRID = AnisoGrid(24, 6, 4)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _raw(n=48, n_img=160, seed=0):
    """raw_samples-like arrays, their true masks (n, 2) and tangent angles."""
    rng = np.random.default_rng(seed)
    wi = _unit(np.abs(rng.normal(size=(n_img, 3)) * [1, 1, 0.6]) * [1, 1, 0.5] + [0, 0, 0.3])
    wo = _unit(np.abs(rng.normal(size=(n_img, 3)) * [0.5, 0.5, 0.3]) * [-1, -1, 1] + [0, 0, 0.5])
    ang = np.linspace(0, np.pi, n, endpoint=False)
    c, s = np.cos(ang)[None, :, None], np.sin(ang)[None, :, None]

    def local(d):                            # (n_img, 3) -> (n_img, n, 3): turned by -ang
        x, y, z = (d[:, None, i:i + 1] for i in range(3))
        xy = [c * x + s * y, -s * x + c * y]
        return np.concatenate(xy + [np.broadcast_to(z, xy[0].shape)], axis=2)
    li, lo = local(wi), local(wo)
    h = _unit(li + lo)
    round_ = np.full(h.shape[:2], 0.3)
    streak = 4.0 * np.exp(-(h[..., 0] / 0.12) ** 2 - (h[..., 1] / 0.5) ** 2)
    m = rng.uniform(0, 1, n)
    masks = np.stack([m, 1 - m], axis=1)
    f = (masks[None, :, 0] * round_ + masks[None, :, 1] * streak)[..., None] * [1.0, 0.9, 0.8]
    tex = np.stack([np.zeros(n, int), np.arange(n)], axis=1)
    raw = SimpleNamespace(wi=li.astype(np.float32), wo=lo.astype(np.float32),
                          f=f.astype(np.float32), c=np.ones_like(f, np.float32), tex=tex)
    return raw, masks, ang


def test_nearest_cells_wrap_the_periodic_axis_and_clamp_the_others():
    g = AnisoGrid(4, 3, 5)
    x = np.array([[-0.7, 3.6, 1.2, -0.6], [1.4, 0.2, 2.6, 4.6]])
    got = pooled.nearest_cells(g, x)
    want = [np.ravel_multi_index(i, g.shape) for i in [(0, 3, 1, 4), (1, 0, 2, 0)]]
    assert got.tolist() == want


def test_pooling_keeps_samples_above_the_horizon_with_confidence():
    raw, _, _ = _raw()
    raw.c[0, 0, 1] = 0.0                     # one channel refused: the sample goes
    raw.wo[1, 2] = [0.0, 0.6, -0.8]          # below the horizon: the sample goes
    P = pooled.pool(raw, GRID)
    assert len(P.t) == raw.f.shape[0] * raw.f.shape[1] - 2
    assert P.t.max() == raw.f.shape[1] - 1 and np.all(P.scale > 0)


def test_the_true_masks_are_a_fixed_point_and_the_objective_never_rises():
    raw, masks, _ = _raw()
    P = pooled.pool(raw, GRID)
    fit = pooled.pooled_acls(P, masks, lam=0.0, mu=100.0, n_columns=50, max_iter=10)
    r = np.corrcoef(fit.W[:, 1], masks[:, 1])[0, 1]
    assert r > 0.99
    assert np.all(np.diff(fit.objective) <= 1e-9 * abs(fit.objective[0]))
    assert fit.method == "pooled-acls" and fit.H.shape == (2, 3 * P.n_cells)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_alternation_finds_the_turning_material_from_a_rough_start(seed):
    """From hard weights that are right for 70% of the texels (as a Ward k-means gives),
    the alternation recovers the soft masks."""
    raw, masks, _ = _raw(seed=seed)
    rng = np.random.default_rng(seed)
    hard = (masks[:, 1] > 0.5).astype(int)
    flip = rng.uniform(size=len(hard)) < 0.3
    hard[flip] = 1 - hard[flip]
    W0 = np.eye(2)[hard]
    P = pooled.pool(raw, GRID)
    fit = pooled.pooled_acls(P, W0, lam=10.0, mu=100.0, n_columns=50)
    r0 = np.corrcoef(W0[:, 1], masks[:, 1])[0, 1]
    r = np.corrcoef(fit.W[:, 1], masks[:, 1])[0, 1]
    assert r0 < 0.7 and r > 0.98, (r0, r)


def test_ward_start_clusters_the_features():
    rng = np.random.default_rng(0)
    F = np.concatenate([rng.normal(0, 0.1, (30, 6)), rng.normal(3, 0.1, (20, 6))])
    W = pooled.ward_start(F, 2, seed=0)
    lab = W.argmax(axis=1)
    assert W.sum(axis=1).tolist() == [1.0] * 50
    assert len(set(lab[:30])) == 1 and len(set(lab[30:])) == 1 and lab[0] != lab[-1]


def test_fill_tangents_takes_the_brushing_of_the_anisotropic_neighbours():
    H, W = 12, 12
    normals = np.zeros((H, W, 3), np.float32)
    normals[..., 2] = 1
    tangents = np.zeros((H, W, 3), np.float32)
    tangents[..., 1] = 1                     # brushed along y ...
    aniso = np.full(H * W, 4.0)
    rng = np.random.default_rng(0)
    round_ = np.zeros((H, W), bool)
    round_[4:8, 4:8] = True                  # ... except a round patch, tangents arbitrary
    a = rng.uniform(0, np.pi, round_.sum())
    tangents[round_] = np.stack([np.cos(a), np.sin(a), 0 * a], axis=1)
    aniso[round_.ravel()] = 1.1
    got = fill_tangents(normals, tangents, np.arange(H * W), aniso)
    assert np.allclose(np.abs(got[round_][:, 1]), 1.0, atol=1e-3)       # now along y
    assert np.array_equal(got[~round_], tangents[~round_])                # the others kept
    assert fill_tangents(normals, tangents, np.arange(H * W), np.ones(H * W)) is tangents


def test_pooled_weights_separate_a_swirling_brushed_metal_capture(tmp_path):
    """Through decompose's step 2 on a synthetic capture (16 x 16, 200 images: red paper,
    gold foil, green ink and a Ward brushed metal whose tangent swirls), in the Ward
    frames with the tangents filled: SACLS on the per-texel anisotropic-grid matrix
    separates the true masks to 0.71 (matched correlation), the pooled weights to 0.997.
    (The isotropic grid gives 0.93.)"""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from roundtrip import load_truth, matched_correlations
    from ist_addon import decompose as D
    from ist_addon.alternate import texel_frames
    from ist_addon.capture import load_capture
    from ist_addon.factor import sacls
    from ist_addon.matrix import subsample
    from ist_addon.progress import as_progress
    from ist_addon.synth import make_capture
    d = make_capture(tmp_path / "cap", preset="demo", size=(16, 16), n_images=200, anisotropic=True, seed=4)
    cap, masks = load_capture(d), load_truth(d)
    K, grid = len(masks), AnisoGrid()
    n, t, obs = texel_frames(cap, as_progress(None))
    t = fill_tangents(n, t, obs.index, obs.anisotropy)
    sub, _ = subsample(cap, n_columns=50, n_rows=2, mode="grid", grid=grid, normals=n, tangents=t)
    opts = D.Options(terms=K, grid="anisotropic", normals="on", pbr=False).validate()
    Vf, Cf = D.rows_for_fit(sub.V, sub.C, "brdf")
    old = sacls(Vf, K, opts.lam, opts.mu, C=None if Cf.min() >= 1 else Cf, seed=0)
    new, stats = D.pooled_weights(cap, opts, grid, K, n, t, obs, sub, as_progress(None), None,
                                  D.DEFAULT_TEXELS_PER_BLOCK)

    def separation(W):
        maps = np.zeros((K, 16 * 16))
        maps[:, sub.texels[:, 0] * 16 + sub.texels[:, 1]] = W.T
        return np.mean([r for *_, r in matched_correlations(maps.reshape(K, 16, 16), masks)])
    s_old, s_new = separation(old.W), separation(new.W)
    print(f"\n[pooled] separation: SACLS on the per-texel matrix {s_old:.3f}, pooled {s_new:.3f}")
    assert s_new >= 0.95 and s_new > s_old + 0.1
    cells, G, B, conf = stats
    assert G.shape == (len(cells), K, K) and B.shape == (len(cells), K, 3) and conf.shape == (K, len(cells))


def test_the_bases_pool_every_texel_for_curved_samples_with_colour_on_the_brdfs():
    """feeds_bases: Tree 3 with colour on the BRDFs, when the pooled samples fit; on the
    isotropic grid for a curved sample only; the weights pool (applies) on the
    anisotropic grid only."""
    big = pooled.MAX_SAMPLES // 8 + 1
    iso = ("isotropic", "brdf")
    assert pooled.feeds_bases(*iso, True, False, 100, 40)
    assert not pooled.feeds_bases(*iso, True, True, 100, 40)              # flat: the full rows
    assert not pooled.feeds_bases(*iso, False, False, 100, 40)            # no texel frames
    assert not pooled.feeds_bases("isotropic", "weights", True, False, 100, 40)
    assert not pooled.feeds_bases(*iso, True, False, big, 1)              # 8 cells a sample
    assert pooled.feeds_bases("anisotropic", "brdf", True, True, big, 1)  # the nearest cell
    assert pooled.applies("anisotropic", "brdf", True, 100, 40)
    assert not pooled.applies("isotropic", "brdf", True, 100, 40)


def test_a_splatted_sample_shares_its_weight_among_the_cells_around_it():
    """corners_of: multilinear shares that sum to 1, at the cells whose centres surround
    the sample; the shares interpolate the corners' coordinates back to the sample's."""
    from ist_addon.grid import IsoGrid
    grid = IsoGrid(10, 6, 4)
    x = np.random.default_rng(1).uniform([0.5, 0.5, 0.0], [8.5, 4.5, 4.0], size=(500, 3))
    parts = list(pooled.corners_of(grid, x))
    assert len(parts) == 8
    assert np.allclose(sum(share for _, share in parts), 1.0)
    back = np.zeros((500, 2))
    for cell, share in parts:
        centre = np.stack(np.unravel_index(cell, grid.shape), 1)
        gap = np.abs(centre - x)
        gap[:, 2] = np.minimum(gap[:, 2], 4 - gap[:, 2])                       # phi_d wraps
        assert np.all(gap[share > 0] < 1.0)
        back += share[:, None] * centre[:, :2]
    assert np.allclose(back, x[:, :2])


def test_splat_stats_are_the_normal_equations_of_the_splatted_samples():
    """splat_stats against the pooled normal equations written out sample by sample."""
    from ist_addon.grid import IsoGrid
    grid = IsoGrid(8, 5, 4)
    rng = np.random.default_rng(2)
    n_img, n = 30, 6
    wi = _unit(rng.normal(size=(n_img, n, 3)) * [1, 1, 0.3] + [0, 0, 1]).astype(np.float32)
    wo = _unit(rng.normal(size=(n_img, n, 3)) * [1, 1, 0.3] + [0, 0, 1]).astype(np.float32)
    raw = SimpleNamespace(wi=wi, wo=wo, f=rng.random((n_img, n, 3)).astype(np.float32),
                          c=rng.uniform(0.2, 1, (n_img, n, 3)).astype(np.float32))
    W = rng.random((n, 2))
    cells, G, B, conf = pooled.splat_stats(raw, grid, W)
    Gd, Bd = np.zeros((grid.n_cells, 2, 2)), np.zeros((grid.n_cells, 2, 3))
    x = grid.coords(wi.reshape(-1, 3), wo.reshape(-1, 3))
    for cell, share in pooled.corners_of(grid, x):
        for s_, (cl, sh) in enumerate(zip(cell, share)):
            w = float(raw.c.reshape(-1, 3)[s_].min()) * sh
            Wk = W[s_ % n]
            Gd[cl] += w * np.outer(Wk, Wk)
            Bd[cl] += w * np.outer(Wk, raw.f.reshape(-1, 3)[s_])
    assert np.allclose(G, Gd[cells]) and np.allclose(B, Bd[cells])
    assert set(np.flatnonzero(Gd[:, 0, 0] > 0)) == set(cells) and conf.shape == (2, len(cells))


def test_a_sphere_pools_every_texel_into_the_tabular_bases(tmp_path, monkeypatch):
    """A Ward sphere in the DiLiGenT layout (36 x 44, 96 lights, alpha 0.12), every 6th
    image held out, K = 1: the tabular basis from the ~100 full rows alone relights them
    at 0.41 (relative RMS), from every texel's splatted samples at 0.13 (issue 15,
    section 2; the DiLiGenT ball: 0.121 -> 0.084)."""
    from capture_fixtures import write_diligent_sphere
    from ist_addon import decompose as D
    from ist_addon.capture import load_capture
    from ist_addon.geometry import texel_positions
    from ist_addon.heldout import score, split
    from ist_addon.relight import relight
    write_diligent_sphere(tmp_path / "ball", M=96)
    cap = load_capture(tmp_path / "ball")
    assert not cap.planar
    train, held = split(cap, 6)
    pos = texel_positions(cap).reshape(-1, 3)
    opts = D.Options(terms=1, pbr=False, levels="tabular").validate()

    def heldout():
        tree = D.decompose(train, opts)
        return score(cap, held, {"t": lambda e: relight(tree, e.light, e.view, e.intensity,
                                                        positions=pos)})["t"]["relative"]
    new = heldout()
    monkeypatch.setattr(pooled, "feeds_bases", lambda *a: False)
    old = heldout()
    print(f"\n[pooled bases] held-out tabular: full rows {old:.3f}, every texel {new:.3f}")
    assert new < 0.5 * old
