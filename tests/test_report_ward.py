"""The Ward baselines of Figs. 16-17 in the report (ist_addon/report_ward.py)."""

import json

import numpy as np
import pytest

from ist_addon.capture import load_capture
from ist_addon.report import compare_terms, write_report
from ist_addon.report_ward import cell_directions
from ist_addon.rusink import fold_phi_d, to_frame, to_rusink
from ist_addon.synth.generator import make_capture


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return make_capture(tmp_path_factory.mktemp("rw") / "cap", preset="tiny", seed=3)


def test_ward_curves_on_the_observations_are_the_fits_own_rms(tiny):
    cmp = compare_terms(tiny, 3)
    print(f"\n[report ward, observations] SACLS {np.round(cmp['sacls'], 4).tolist()}; Ward per "
          f"texel {cmp['ward_texel']:.4f}; Ward + k-means {np.round(cmp['ward_kmeans'], 4).tolist()}")
    assert cmp["mode"] == "observations" and cmp["K"] == [1, 2, 3]
    assert all(len(cmp[m]) == 3 for m in ("sacls", "pca", "nmf", "kmeans", "ward_kmeans"))
    assert np.isfinite(cmp["ward_texel"]) and cmp["ward_texel"] > 0
    # Every image is a column here, so the matrix entries are exactly the samples the
    # Ward fits were scored on in normals/baselines.py: same samples, same units.
    assert cmp["cells"] == load_capture(tiny).n_images
    raw = cmp["ward_samples_rms"]
    np.testing.assert_allclose(cmp["ward_texel"], raw["texel"], rtol=1e-5)
    np.testing.assert_allclose(cmp["ward_kmeans"], raw["kmeans"], rtol=1e-5)
    km = np.array(cmp["ward_kmeans"])
    assert np.all(km[1:] <= 1.1 * km[:-1])              # more clusters: not worse (10% slack)
    assert km.min() >= cmp["ward_texel"]                 # a shared BRDF fits no better
    assert km[0] > 1.5 * km[-1]                          # one material cannot fit two


def test_grid_cells_map_back_to_their_angles_in_the_texel_frame(tiny):
    from ist_addon.matrix import subsample
    cap = load_capture(tiny)
    H, W = cap.height, cap.width
    rng = np.random.default_rng(0)
    n = rng.normal(size=(H, W, 3)) * 0.2 + [0, 0, 1]
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    t = np.cross(n, [0.3, 1.0, 0.0])
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    sub, _ = subsample(cap, n_rows=1, mode="grid", normals=n, tangents=t)
    rows = np.array([0, 17, 100, len(sub.texels) - 1])
    wi, wo, cos_ref = cell_directions(sub, cap, rows, n, t)
    r, c = sub.texels[rows, 0], sub.texels[rows, 1]
    nn, tt = n[r, c][:, None, None], t[r, c][:, None, None]
    th, _, td, pd = to_rusink(to_frame(wi, nn, tt), to_frame(wo, nn, tt))
    np.testing.assert_allclose(th, np.broadcast_to(sub.angles[None, :, None, 0], th.shape), atol=1e-6)
    np.testing.assert_allclose(td, np.broadcast_to(sub.angles[None, :, None, 1], td.shape), atol=1e-6)
    d = np.abs(fold_phi_d(pd) - sub.angles[None, :, None, 2])
    assert np.all((np.minimum(d, np.pi - d) < 1e-5) | (td < 1e-6))   # phi_d undefined at theta_d = 0
    np.testing.assert_allclose(np.broadcast_to(cos_ref, th.shape), np.sum(wi * nn, -1), atol=1e-9)


def test_report_shows_the_ward_baselines_and_the_normals_trace(tiny, tmp_path):
    from test_tree_io import make_tree
    tree = make_tree(np.random.default_rng(0), H=16, W=16, K=2)        # a Tree 3 tree
    tree.errors = {"normals": {"iterations": 2, "trace": [0.3, 0.25, 0.251], "init": "ward",
                               "kept": 1}}
    index = write_report(tree, tmp_path / "rep", tiny, max_terms=2)
    html = index.read_text()
    cmp = json.loads((tmp_path / "rep" / "terms.json").read_text())
    print(f"\n[report ward, grid in the tree's frames] SACLS {np.round(cmp['sacls'], 4).tolist()}; "
          f"Ward per texel {cmp['ward_texel']:.4f}; Ward + k-means "
          f"{np.round(cmp['ward_kmeans'], 4).tolist()}")
    assert cmp["mode"] == "grid" and len(cmp["ward_kmeans"]) == 2 and cmp["ward_texel"] > 0
    assert min(cmp["ward_kmeans"]) >= cmp["ward_texel"]
    assert "a Ward fit per texel and Ward + k-means" in html and "f_r (1/sr)" in html
    assert f"{cmp['ward_texel']:.5g}" in html and "averaged over 8 phi_h" in html
    assert "2 iterations after the ward initialization" in html and "0.3 -&gt; 0.25 -&gt; 0.251" in html
    for f in ("terms.png", "normals.png"):
        assert (tmp_path / "rep" / f).stat().st_size > 0
    # Without the Ward fits the comparison says nothing about them.
    cmp2 = compare_terms(tiny, 1, ward=False)
    assert "ward_texel" not in cmp2 and "ward_kmeans" not in cmp2
