"""Synthetic capture generator: BRDFs, masks, maps, writer, CLI (PAPER_NOTES Section 3)."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ist_addon.capture import load_capture, read_image
from ist_addon.errors import ISTError
from ist_addon.geometry import observe
from ist_addon.imageio import read_pixels
from ist_addon.synth import brdf, make_capture
from ist_addon.synth.masks import (bayer_matrix, emboss_normals, halftone, make_masks,
                                   soft_weights, swirl_tangents)
from ist_addon.synth.plan import hemisphere_plan

ROOT = Path(__file__).resolve().parents[1]


def _hemi_uniform(n, rng):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _albedo(lobe_or_mat, wi_dir, n=200_000, seed=0):
    """Monte Carlo directional albedo integral f cos(theta_o) dw_o (uniform hemisphere)."""
    rng = np.random.default_rng(seed)
    wo = _hemi_uniform(n, rng)
    wi = np.broadcast_to(wi_dir, wo.shape)
    mat = lobe_or_mat if "lobes" in lobe_or_mat else {"lobes": [lobe_or_mat]}
    f = brdf.eval_material(mat, wi, wo)
    return (f * wo[:, 2:3]).mean(axis=0) * 2 * np.pi


@pytest.mark.parametrize("name", sorted(brdf.LIBRARY))
def test_library_materials_conserve_energy_and_are_reciprocal(name):
    mat = brdf.LIBRARY[name]
    for t in (0.0, 0.7, 1.3):
        a = _albedo(mat, np.array([np.sin(t), 0.0, np.cos(t)]))
        assert np.all(a <= 1.0 + 0.03), (name, t, a)
        assert np.all(a > 0)
    rng = np.random.default_rng(1)
    wi, wo = _hemi_uniform(500, rng), _hemi_uniform(500, rng)
    assert np.allclose(brdf.eval_material(mat, wi, wo), brdf.eval_material(mat, wo, wi))


def test_lambert_albedo_and_lobe_shapes():
    a = _albedo({"type": "lambert", "albedo": [0.5, 0.2, 0.9]}, np.array([0, 0, 1.0]))
    assert np.allclose(a, [0.5, 0.2, 0.9], rtol=0.01)
    wi = np.array([[np.sin(0.5), 0, np.cos(0.5)]])
    mirror = wi * [-1, -1, 1]
    off = np.array([[np.sin(0.1), 0, np.cos(0.1)]])
    g = {"type": "ggx", "alpha": 0.2, "F0": [0.9, 0.9, 0.9]}
    assert brdf.eval_lobe(g, wi, mirror)[0, 0] > 10 * brdf.eval_lobe(g, wi, off)[0, 0]
    r = {"type": "retro", "rho": [0.5, 0.5, 0.5], "n": 40}
    assert brdf.eval_lobe(r, wi, wi)[0, 0] > 10 * brdf.eval_lobe(r, wi, mirror)[0, 0]
    # Ward is anisotropic: stretching along the tangent (x) differs from along y
    w = {"type": "ward", "rho_s": [0.5] * 3, "alpha_x": 0.1, "alpha_y": 0.4}
    wx = np.array([[np.sin(0.4), 0, np.cos(0.4)]])
    wy = np.array([[0, np.sin(0.4), np.cos(0.4)]])
    n = np.array([[0, 0, 1.0]])
    assert brdf.eval_lobe(w, wy, n)[0, 0] > 2 * brdf.eval_lobe(w, wx, n)[0, 0]
    # below the horizon: zero
    below = np.array([[0.3, 0, -0.95]])
    for lobe in (g, r, w, {"type": "lambert", "albedo": 1.0}):
        assert np.all(brdf.eval_lobe(lobe, below, n) == 0)


def test_soft_weights_sum_to_one_and_halftone_keeps_density():
    rng = np.random.default_rng(0)
    w = soft_weights((64, 64), 3, rng)
    assert w.shape == (3, 64, 64) and w.dtype == np.float32
    assert np.allclose(w.sum(axis=0), 1, atol=1e-5) and w.min() >= 0
    for method in ("bayer", "diffusion"):
        h = halftone(w, method)
        assert set(np.unique(h)) <= {0.0, 1.0}
        assert np.all(h.sum(axis=0) == 1)
        # material density over 8x8 blocks follows the soft weights
        blk = lambda a: a.reshape(3, 8, 8, 8, 8).mean(axis=(2, 4))
        assert np.abs(blk(h) - blk(w)).mean() < 0.06
    t = bayer_matrix(8)
    assert sorted(t.ravel()) == sorted((np.arange(64) + 0.5) / 64)
    hard = make_masks((32, 32), 4, np.random.default_rng(1), "hard")
    assert np.all(hard.sum(axis=0) == 1)
    with pytest.raises(ValueError):
        make_masks((8, 8), 2, rng, "plaid")


def test_normals_and_tangents():
    H = W = 32
    y, x = np.mgrid[0:H, 0:W]
    height = 0.001 * np.sin(x / 4.0)                       # ridges along columns
    n = emboss_normals(height, (0.1, 0.1))
    assert np.allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5)
    assert np.abs(n[..., 1]).max() < 1e-6 and np.abs(n[..., 0]).max() > 0.05
    # the normal leans away from the uphill direction
    gx = np.gradient(height, axis=1)
    assert np.all(np.sign(n[..., 0][np.abs(gx) > 1e-5]) == -np.sign(gx[np.abs(gx) > 1e-5]))
    t = swirl_tangents(n)
    assert np.allclose(np.sum(t * n, axis=-1), 0, atol=1e-5)
    assert np.allclose(np.linalg.norm(t, axis=-1), 1, atol=1e-5)


def test_plan_denser_near_specular_and_above_horizon():
    rng = np.random.default_rng(0)
    L, V = hemisphere_plan(2000, rng)
    assert np.all(L[:, 2] >= np.cos(np.radians(80)) - 1e-9)
    assert np.all(V[:, 2] >= np.cos(np.radians(80)) - 1e-9)
    h = L + V
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    near_peak = np.mean(np.arccos(h[:, 2]) < np.radians(10))
    # uniform independent directions put about 4% there; the plan about 40%
    assert near_peak > 0.3
    again = hemisphere_plan(2000, np.random.default_rng(0))
    assert np.array_equal(again[0], L)


def _tree_hash(folder):
    h = hashlib.sha256()
    for p in sorted(Path(folder).rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_tiny_capture_layout_truth_and_pixels_match_the_model(tmp_path):
    out = make_capture(tmp_path / "cap", preset="tiny", seed=3)
    assert (out / "capture.json").is_file()
    doc = json.loads((out / "capture.json").read_text())
    assert doc["format"] == "ist-capture" and doc["version"] == 1 and doc["rectified"] is True
    truth = json.loads((out / "truth" / "materials.json").read_text())
    K = len(truth["materials"])
    masks = np.stack([read_pixels(out / "truth" / m).rgb[..., 0] for m in truth["masks"]])
    assert masks.shape == (K, 16, 16)
    assert np.allclose(masks.sum(axis=0), 1, atol=1e-5)
    assert read_pixels(out / "truth" / "normals.exr").rgb.shape == (16, 16, 3)
    assert read_pixels(out / "truth" / "tangents.exr").rgb.shape == (16, 16, 3)
    # no temporary folders left beside it
    assert [p.name for p in tmp_path.iterdir()] == ["cap"]
    cap = load_capture(out)
    assert cap.n_images == 24 and (cap.width, cap.height) == (16, 16)
    for e in cap.entries[:5]:
        rgb, valid = read_image(cap, e)
        o = observe(cap, e, rgb, valid)
        f = np.zeros((256, 3))
        for k, m in enumerate(truth["materials"]):
            f += masks[k].reshape(-1, 1) * brdf.eval_material(m, o.wi.astype(float),
                                                             o.wo.astype(float))
        assert np.allclose(o.f_r, f, rtol=1e-4, atol=1e-6)


def test_same_seed_byte_identical_other_seed_differs(tmp_path):
    kw = dict(preset="tiny", n_images=6, noise=0.02, misregistration=0.3)
    a = make_capture(tmp_path / "a", seed=7, **kw)
    b = make_capture(tmp_path / "b", seed=7, **kw)
    c = make_capture(tmp_path / "c", seed=8, **kw)
    assert _tree_hash(a) == _tree_hash(b)
    assert _tree_hash(a) != _tree_hash(c)


def test_refuses_non_empty_out_unless_force(tmp_path):
    out = tmp_path / "cap"
    out.mkdir()
    (out / "precious.txt").write_text("user data")
    with pytest.raises(ISTError, match="not empty"):
        make_capture(out, preset="tiny", n_images=2)
    assert (out / "precious.txt").read_text() == "user data"
    make_capture(out, preset="tiny", n_images=2, force=True)
    assert not (out / "precious.txt").exists() and (out / "capture.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap"]
    empty = tmp_path / "empty"
    empty.mkdir()
    make_capture(empty, preset="tiny", n_images=2)       # an empty folder is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(ISTError, match="not a folder"):
        make_capture(tmp_path / "file", preset="tiny", n_images=2)


def test_failure_leaves_nothing_behind(tmp_path):
    def boom(done, total):
        if done == 3:
            raise RuntimeError("crash in the middle")
    with pytest.raises(RuntimeError):
        make_capture(tmp_path / "cap", preset="tiny", n_images=6, progress=boom)
    assert list(tmp_path.iterdir()) == []


def test_png8_is_srgb_with_saturation(tmp_path):
    out = make_capture(tmp_path / "cap", preset="tiny", n_images=12, fmt="png8", size=24)
    truth = json.loads((out / "truth" / "materials.json").read_text())
    masks = np.stack([read_pixels(out / "truth" / m).rgb[..., 0] for m in truth["masks"]])
    doc = json.loads((out / "capture.json").read_text())
    assert doc["color_space"] == "srgb"
    cap = load_capture(out)
    sat = 0
    for e in cap.entries:
        rgb, valid = read_image(cap, e)
        sat += int((~valid).sum())
        assert e.exposure > 0
    assert sat > 0                                    # the brightest ~1% clip
    # unsaturated pixels decode back to the linear model within 8-bit precision
    e = cap.entries[0]
    rgb, valid = read_image(cap, e)
    o = observe(cap, e, rgb, valid)
    f = np.zeros((24 * 24, 3))
    for k, m in enumerate(truth["materials"]):
        f += masks[k].reshape(-1, 1) * brdf.eval_material(m, o.wi.astype(float), o.wo.astype(float))
    ok = o.conf > 0
    assert np.allclose(o.f_r[ok], f[ok], rtol=0.03, atol=2e-3 / max(e.exposure, 1e-9))


def test_options_normals_aniso_point_lights_disk_mask(tmp_path):
    out = make_capture(tmp_path / "cap", preset="tiny", n_images=4, normals=True,
                       anisotropic=True, point_lights=True, sample_mask="disk",
                       mask_style="halftone", misregistration=0.5, noise=0.01, fmt="exr-half")
    cap = load_capture(out)
    assert not cap.all_distant
    assert 0.6 < cap.mask.mean() < 0.9
    truth = json.loads((out / "truth" / "materials.json").read_text())
    assert any(l["type"] == "ward" for m in truth["materials"] for l in m["lobes"])
    n = read_pixels(out / "truth" / "normals.exr").rgb
    t = read_pixels(out / "truth" / "tangents.exr").rgb
    assert np.abs(n[..., :2]).max() > 0.01                # embossed, not flat
    assert np.allclose(np.sum(n * t, axis=-1), 0, atol=1e-4)
    rgb, valid = read_image(cap, cap.entries[0])
    assert np.all(rgb[~cap.mask] == 0)


def test_cli_synth_and_refusal(tmp_path):
    env_py = sys.executable
    out = tmp_path / "c"
    r = subprocess.run([env_py, "-m", "ist_addon", "synth", "--preset", "tiny", "--out", str(out),
                        "--images", "3", "--size", "8", "--quiet"], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert load_capture(out).n_images == 3
    r = subprocess.run([env_py, "-m", "ist_addon", "synth", "--preset", "tiny", "--out", str(out),
                        "--quiet"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "not empty" in r.stderr and "--force" in r.stderr
