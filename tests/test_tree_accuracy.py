"""Shade-tree accuracy on the project's own synthetic captures (shade-tree issue).

One 32x32 card capture (4 materials: soft blends, halftoned foil, 1% noise) with 10%
of the directions held out: separation of the true masks (Hungarian matching, mean
Pearson correlation) >= 0.95, with NMF and PCA printed beside it; held-out
cosine-weighted RMS at the 1D level within 1.5x the tabular level.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

from accuracy_tree import main as accuracy_main  # noqa: E402

from ist_addon.capture import load_capture  # noqa: E402
from ist_addon.decompose import Options, decompose  # noqa: E402
from ist_addon.synth import make_capture  # noqa: E402


@pytest.mark.slow
def test_separation_and_held_out_relighting(tmp_path, capsys):
    accuracy_main(["--size", "32", "--images", "400", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    with capsys.disabled():
        print("\n" + "\n".join(out.splitlines()[-2:]))
    import json
    res = json.loads(out[out.index("{"):out.rindex("}") + 1])
    assert res["separation_sacls"] >= 0.95
    assert res["separation_sacls"] > res["separation_nmf"] and res["separation_sacls"] > res["separation_pca"]
    held = res["held_out"]
    assert held["1d"]["rms"] <= 1.5 * held["tabular"]["rms"]


@pytest.mark.parametrize("opts", [
    dict(color_on="weights"),
    dict(curves="hsv"),
    dict(levels="2d"),
    dict(levels="tabular"),
])
def test_tree_options(tmp_path, opts):
    """Every option combination yields a tree of the asked shape that reproduces its data."""
    cap = load_capture(make_capture(tmp_path / "cap", preset="tiny", seed=5))
    tree = decompose(cap, Options(terms=2, **opts))
    assert tree.level == opts.get("levels", "1d")
    chans = 3 if opts.get("color_on") == "weights" else 1
    assert tree.weights.shape == (2, 16, 16, chans)
    for b in tree.bases:
        assert b.tabular is not None
        leaves = [l for t in b.terms for l in t.leaves]
        if tree.level == "tabular":
            assert not leaves
        if opts.get("color_on") == "weights":
            assert all(l.channels == 1 for l in leaves)
        if opts.get("curves") == "hsv":
            assert any(l.space == "hsv" for l in leaves)
    err = tree.errors["levels"][tree.level]
    assert np.isfinite(err["rms"]) and err["relative"] < 0.5


def test_anisotropic_tree_stops_at_parabolic_2d_maps(tmp_path):
    """--grid anisotropic: w_h on the 64x64 parabolic map (Section 4.4.2), 2D level, energy <= 1;
    the Principled fit (pbr/) is written and loads, its lobes turned a quarter (Rotation 1/4:
    the tangent along y) as the brushed metal is wide along y (Ward alpha_y 0.30, alpha_x 0.08)."""
    from ist_addon.decompose import basis_energy
    from ist_addon.grid import AnisoGrid
    from ist_addon.istfile import load_tree, save_tree
    cap = load_capture(make_capture(tmp_path / "cap", preset="demo", size=(12, 12), n_images=200,
                                    materials=["brushed_metal", "white_card"], mask_style="soft", seed=2))
    tree = decompose(cap, Options(terms=2, grid="anisotropic", n_rows=8))
    assert tree.level == "2d" and tree.options["grid"]["kind"] == "anisotropic"
    save_tree(tree, tmp_path / "t.ist")
    tree = load_tree(tmp_path / "t.ist")
    grid = AnisoGrid()
    for b in tree.bases:
        spec = next(t for t in b.terms if t.kind == "specular")
        f = next(l for l in spec.leaves if l.role == "f_h")
        assert f.axes == ("para_u", "para_v") and f.values.shape == (64, 64, 1)
        assert b.tabular.axes == ("para_u", "para_v", "theta_d", "phi_d")
        assert basis_energy(b, grid).max() <= 1.0 + 1e-6
    err = tree.errors["levels"]
    assert err["2d"]["relative"] < 0.5 and err["tabular"]["relative"] < 0.5
    pbr = tree.pbr                      # load_tree validated pbr/params.json and the maps
    assert pbr is not None and pbr.params["grid"]["kind"] == "anisotropic"
    assert {"anisotropic", "anisotropic_rotation"} <= set(pbr.maps)
    for b in pbr.params["bases"]:
        assert b["rel_rms"] < 0.5 and b["n_cells"] > 20
        if b["params"]["anisotropic"] > 0.2:
            assert abs(b["params"]["anisotropic_rotation"] - 0.25) < 0.05, b
    assert max(b["params"]["anisotropic"] for b in pbr.params["bases"]) > 0.2


def test_point_light_capture_uses_grid_mode_and_reports_errors(tmp_path):
    cap = load_capture(make_capture(tmp_path / "cap", preset="tiny", point_lights=True, n_images=100, seed=1))
    tree = decompose(cap, Options(terms=2))
    assert tree.options["matrix_mode"] == "grid"
    levels = tree.errors["levels"]
    assert set(levels) == {"tabular", "2d", "1d"}
    for e in levels.values():
        assert e["on"].startswith("grid cells") and 0 < e["relative"] < 0.5


def test_normals_on_an_embossed_capture(tmp_path, capsys):
    """Tree 3, step 1 (Section 5): Ward-fit frames make the embossed card separable."""
    from accuracy_tree import separation
    from ist_addon.imageio import read_pixels
    cap_dir = make_capture(tmp_path / "cap", preset="demo", size=(24, 24), n_images=200, normals=True, seed=3)
    cap = load_capture(cap_dir)
    truth = np.stack([read_pixels(f).rgb[..., 0] for f in sorted((cap_dir / "truth" / "masks").glob("*.exr"))])
    with_n = decompose(cap, Options(terms=4, normals="on", pbr=False))
    # the weights are what is compared: the 2D/1D levels and the fit only rescale them (the
    # separation, a correlation, does not move), so the baseline stops at the tabular level
    without = decompose(cap, Options(terms=4, normals="off", levels="tabular", pbr=False))
    n_true = read_pixels(cap_dir / "truth" / "normals.exr").rgb
    err = np.degrees(np.arccos(np.clip(np.sum(with_n.normals * n_true, -1), -1, 1)))
    s_with, s_without = separation(with_n.weights[..., 0], truth), separation(without.weights[..., 0], truth)
    with capsys.disabled():
        print(f"\n[normals] mean angular error {err.mean():.2f} deg; separation {s_with:.3f} with normals, "
              f"{s_without:.3f} without")
    assert err.mean() <= 3.0
    assert s_with >= 0.9 and s_with > s_without
    assert with_n.options["matrix_mode"] == "grid" and with_n.tangents is not None
