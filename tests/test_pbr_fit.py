"""The Principled fit of a shade tree (issue 12, item 2): ist_addon/pbr/fit.py, texels.py,
store.py and `python -m ist_addon pbr`.

(a) bases tabulated from eval_principled with known parameters come back, on the
    isotropic grid and on the anisotropic one (w_h on the parabolic map, Anisotropic and
    its Rotation about the tangent +x);
(b) a tiny synthetic capture, decomposed for real, gets valid maps from decompose itself
    (in the tree's one atomic write) and through the `pbr` command;
(c) a bad tree or an unwritable output exits 2 with one message.
"""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ist_addon.errors import ISTError
from ist_addon.grid import AnisoGrid, IsoGrid
from ist_addon.istfile import load_tree, save_tree
from ist_addon.pbr import fit as F
from ist_addon.pbr.store import load_pbr, save_pbr
from ist_addon.pbr.texels import blend_maps
from ist_addon.pbr.tree_fit import fit_tree
from ist_addon.tree import Basis, Leaf, ShadeTree
from ist_addon.levels import grid_axes

ROOT = Path(__file__).resolve().parents[1]

KNOWN = [  # dielectric rough, metal, dielectric smooth
    dict(base_color=(0.6, 0.3, 0.15), metallic=0.0, roughness=0.5),
    dict(base_color=(0.9, 0.7, 0.35), metallic=1.0, roughness=0.3),
    dict(base_color=(0.1, 0.2, 0.5), metallic=0.0, roughness=0.15, specular_ior_level=0.6),
]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "ist_addon", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)


def known_tree(sets=KNOWN, H=12, W=12, grid=None):
    """A tree whose bases are the folded Principled cells of `sets`; texel (0, k) is pure
    basis k, the rest blends them smoothly."""
    grid = grid or IsoGrid()
    wi, wo = grid.centre_dirs()
    ok = grid.horizon_ok()
    coords, names = grid_axes(grid)
    bases = []
    for s in sets:
        v = np.zeros((grid.n_cells, 3))
        v[ok] = F.cell_model({n: np.asarray(x, float) for n, x in s.items()}, wi[ok], wo[ok], 0)
        bases.append(Basis([], Leaf(names, coords, v.reshape(*grid.shape, 3), role="tabular")))
    K = len(sets)
    yy, xx = np.mgrid[0:H, 0:W] / max(H - 1, 1)
    w = np.stack([np.exp(-((xx - c) ** 2 + (yy - 0.5) ** 2) / 0.1) for c in np.linspace(0, 1, K)])
    w = w / w.sum(0)
    w[:, 0, :] = 0.0
    for k in range(K):
        w[k, 0, k] = 1.0
    return ShadeTree(weights=w[..., None].astype(np.float32), bases=bases, level="tabular",
                     mask=np.ones((H, W), bool),
                     options={"grid": grid.to_dict()}, provenance={})


@pytest.fixture(scope="module")
def known():
    tree = known_tree()
    return tree, fit_tree(tree)


def test_recovers_known_parameters(known):
    tree, res = known
    assert res.cells_source.startswith("horizon")
    for s, f in zip(KNOWN, res.bases):
        p = f.params
        assert np.max(np.abs(np.array(p["base_color"]) - s["base_color"])) < 0.02, p
        assert abs(p["roughness"] - s["roughness"]) < 0.05, p
        assert abs(p["metallic"] - s["metallic"]) < 0.1, p
        assert f.rel_rms < 0.02
    # a pure texel carries its basis's parameters
    for k, f in enumerate(res.bases):
        np.testing.assert_allclose(res.maps["base_color"][0, k], f.params["base_color"], atol=1e-5)
        assert abs(res.maps["roughness"][0, k] - f.params["roughness"]) < 1e-5


KNOWN_ANISO = [  # isotropic rough dielectric; brushed metal rotated near the period's end; satin
    dict(base_color=(0.6, 0.3, 0.15), metallic=0.0, roughness=0.5),
    dict(base_color=(0.9, 0.7, 0.35), metallic=1.0, roughness=0.3, anisotropic=0.8,
         anisotropic_rotation=0.47),
    dict(base_color=(0.1, 0.2, 0.5), metallic=0.0, roughness=0.35, anisotropic=0.6,
         anisotropic_rotation=0.2),
]


def test_recovers_known_anisotropic_parameters(tmp_path):
    """The anisotropic path on a small parabolic grid (24x24 w_h x 10 theta_d x 8 phi_d;
    decompose's is 64x64x30x15): every parameter back, Rotation modulo its period 1/2
    (0.47 sits next to 0.5 = 0), and the maps carry Anisotropic and its Rotation."""
    grid = AnisoGrid(24, 10, 8)
    wi, wo = grid.centre_dirs()
    ok = grid.horizon_ok()
    idx = np.stack(np.unravel_index(np.flatnonzero(ok), grid.shape), -1)
    np.testing.assert_allclose(grid.coords(wi[ok], wo[ok]), idx, atol=1e-9)   # centres bin back
    tree = known_tree(KNOWN_ANISO, grid=grid)
    res = fit_tree(tree)
    assert F.tree_grid(tree) == grid
    for s, f in zip(KNOWN_ANISO, res.bases):
        p = f.params
        assert np.max(np.abs(np.array(p["base_color"]) - s["base_color"])) < 0.02, p
        assert abs(p["roughness"] - s["roughness"]) < 0.02, p
        assert abs(p["metallic"] - s["metallic"]) < 0.05, p
        assert abs(p["anisotropic"] - s.get("anisotropic", 0.0)) < 0.03, p
        if s.get("anisotropic"):
            d = (p["anisotropic_rotation"] - s["anisotropic_rotation"] + 0.25) % 0.5 - 0.25
            assert abs(d) < 0.01 and 0 <= p["anisotropic_rotation"] < 0.5, p
        assert f.rel_rms < 0.02
    assert set(res.names) == set(F.BASE + F.ANISO)
    for k, f in enumerate(res.bases):
        assert abs(res.maps["anisotropic"][0, k] - f.params["anisotropic"]) < 1e-5
    assert abs(res.maps["anisotropic_rotation"][0, 1] - KNOWN_ANISO[1]["anisotropic_rotation"]) < 0.01
    out = save_tree(tree, tmp_path / "a.ist")
    save_pbr(out, res, tree)
    mat = load_pbr(out)
    assert mat.params["grid"]["kind"] == "anisotropic" and "anisotropic_rotation" in mat.maps


def test_blend_is_linear_in_base_colour_and_keeps_scale():
    fits = [F.BasisFit({"base_color": [0.2, 0.4, 0.6], "metallic": 0.0, "roughness": 0.2,
                        "specular_ior_level": 0.5, "specular_tint": [1, 1, 1]}, 0, 0, 1),
            F.BasisFit({"base_color": [0.8, 0.6, 0.2], "metallic": 1.0, "roughness": 0.6,
                        "specular_ior_level": 0.5, "specular_tint": [1, 1, 1]}, 0, 0, 1)]
    w = np.zeros((2, 1, 3, 1), np.float32)
    w[:, 0, 0, 0] = (0.5, 0.5)          # an even mix
    w[:, 0, 1, 0] = (1.0, 0.0)          # pure dielectric at twice the scale below
    w[:, 0, 2, 0] = (0.0, 0.0)          # no material
    m = blend_maps(w, fits, F.BASE)
    np.testing.assert_allclose(m["base_color"][0, 0], [0.5, 0.5, 0.4], atol=1e-6)
    assert abs(m["metallic"][0, 0] - 0.5) < 1e-6 and abs(m["roughness"][0, 0] - 0.4) < 1e-6
    assert abs(m["specular_ior_level"][0, 0] - 0.5) < 1e-6    # (1 - metallic) scales it already
    np.testing.assert_allclose(m["base_color"][0, 2], 0.0)
    w2 = w.copy()
    w2[0, 0, 1, 0] = 2.0
    m2 = blend_maps(w2, fits, F.BASE)
    np.testing.assert_allclose(m2["base_color"][0, 1], [0.4, 0.8, 1.0], atol=1e-6)  # clipped
    assert abs(m2["specular_ior_level"][0, 1] - 1.0) < 1e-6


def test_saved_maps_load_and_are_validated(known, tmp_path):
    tree, res = known
    out = save_tree(tree, tmp_path / "k.ist")
    assert load_pbr(out) is None                      # no fit yet
    save_pbr(out, res, tree)
    mat = load_pbr(out)
    assert set(mat.maps) == set(res.names) == set(F.BASE)
    assert mat.maps["base_color"].shape == (12, 12, 3) and mat.maps["metallic"].shape == (12, 12)
    np.testing.assert_allclose(mat.maps["roughness"], res.maps["roughness"], atol=1e-6)
    doc = json.loads((out / "pbr" / "params.json").read_text())
    assert doc["distribution"] == "MULTI_GGX" and len(doc["bases"]) == 3
    assert doc["bases"][1]["params"]["metallic"] > 0.9
    # a map out of range names its file
    from ist_addon.imageio import write_exr
    bad = np.full((12, 12), 1.5, np.float32)
    write_exr(out / "pbr" / "metallic.exr", bad)
    with pytest.raises(ISTError, match=r"metallic\.exr: metallic: values in \[1\.5"):
        load_pbr(out)
    write_exr(out / "pbr" / "metallic.exr", np.zeros((5, 12), np.float32))
    with pytest.raises(ISTError, match=r"metallic\.exr: metallic is 12x5x1, expected 12x12x1"):
        load_pbr(out)
    write_exr(out / "pbr" / "metallic.exr", np.full((12, 12), np.nan, np.float32))
    with pytest.raises(ISTError, match=r"metallic\.exr: metallic: 144 non-finite"):
        load_pbr(out)


# ---------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def synth_capture(tmp_path_factory):
    cap = tmp_path_factory.mktemp("pbr") / "cap"
    p = _run("synth", "--preset", "demo", "--size", "16", "--images", "40", "--out", cap)
    assert p.returncode == 0, p.stderr
    return cap


@pytest.fixture(scope="module")
def decomposed(synth_capture, tmp_path_factory):
    """decompose with the fit (the default), JSON progress: (tree folder, the process)."""
    out = tmp_path_factory.mktemp("pbr_decompose") / "d.ist"
    return out, _run("decompose", synth_capture, "-o", out, "--terms", "3", "--progress", "json")


@pytest.fixture(scope="module")
def synth_tree(decomposed, tmp_path_factory):
    """The decomposed tree saved without its fit (what --no-pbr writes, less tree.json's
    `pbr: false`, which test_rectify checks): the `pbr` command adds it."""
    tree = load_tree(decomposed[0])
    tree.pbr = None
    out = save_tree(tree, tmp_path_factory.mktemp("pbr_bare") / "t.ist")
    assert not (out / "pbr").exists()
    return out


def test_decompose_fits_into_its_own_tree(decomposed, tmp_path):
    """decompose runs the fit (cells: its own confidence) and writes pbr/ in the tree's
    one atomic write; load_tree attaches it, and save_tree writes it back unchanged."""
    sys.path.insert(0, str(ROOT / "tools"))
    from tree_hash import tree_hashes
    out, p = decomposed
    assert p.returncode == 0, p.stderr
    stages = [json.loads(l)["stage"] for l in p.stderr.splitlines() if l.startswith("{")]
    assert stages.index("errors") < stages.index("pbr") < stages.index("save")
    assert "pbr: Principled fit (pbr/), relative error per basis" in p.stdout
    doc = json.loads((out / "pbr" / "params.json").read_text())
    assert doc["cells"]["source"] == "given" and len(doc["bases"]) == 3
    assert json.loads((out / "tree.json").read_text())["options"]["pbr"] is True
    assert not [n for n in os.listdir(out.parent) if n.startswith(".")]     # no temporaries
    tree = load_tree(out)
    assert tree.pbr is not None and set(tree.pbr.maps) == set(doc["maps"])
    for b in doc["bases"]:
        assert np.isfinite(b["rel_rms"]) and b["n_cells"] > 20
    again = save_tree(tree, tmp_path / "again.ist")
    pbr_files = lambda t: {k: v for k, v in tree_hashes(t).items() if k.startswith("pbr/")}
    assert pbr_files(again) == pbr_files(out) and len(pbr_files(out)) == 1 + len(doc["maps"])
    tree.pbr = None                                   # dropped: the tree saves without it
    assert not (save_tree(tree, tmp_path / "bare.ist") / "pbr").exists()


def test_pbr_command_end_to_end(synth_tree):
    p = _run("pbr", synth_tree)
    assert p.returncode == 0, p.stderr
    assert "cells: capture" in p.stdout               # measured cells from the provenance
    mat = load_pbr(synth_tree)
    tree = load_tree(synth_tree)
    assert len(mat.params["bases"]) == tree.n_terms == 3
    for name, a in mat.maps.items():
        assert a.shape[:2] == tree.shape and np.all(np.isfinite(a))
    inside = tree.mask
    assert mat.maps["base_color"][inside].max() > 0.05
    for b in mat.params["bases"]:
        assert np.isfinite(b["rel_rms"]) and b["n_cells"] > 20
    # a second run without --force refuses, with --force replaces
    p = _run("pbr", synth_tree)
    assert p.returncode == 2 and "--force" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    p = _run("pbr", synth_tree, "--force", "--no-coat")
    assert p.returncode == 0, p.stderr
    assert not [n for n in os.listdir(synth_tree) if n.startswith(".pbr")]   # no temporaries


def test_bad_tree_exits_2_with_one_message(tmp_path):
    (tmp_path / "x.ist").mkdir()
    p = _run("pbr", tmp_path / "x.ist")
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "tree.json" in lines[0], p.stderr


def test_unwritable_output_exits_2(known, tmp_path, monkeypatch, capsys):
    from ist_addon import atomic, cli
    tree, _ = known
    out = save_tree(tree, tmp_path / "k.ist")
    if os.geteuid() != 0:
        os.chmod(out, 0o555)
    else:                       # root writes anywhere: the folder refuses as a read-only one would
        real = os.mkdir

        def refuse(p, *a, **k):
            if Path(p).parent == out:
                raise PermissionError(errno.EACCES, "Permission denied", str(p))
            return real(p, *a, **k)
        monkeypatch.setattr(atomic.os, "mkdir", refuse)
    try:
        assert cli.main(["pbr", str(out)]) == 2
    finally:
        os.chmod(out, 0o755)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pbr: cannot write" in err[0] and "ermission denied" in err[0]
    assert not (out / "pbr").exists()
