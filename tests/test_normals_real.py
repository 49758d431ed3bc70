"""tools/check_normals_real.py: on a DiLiGenT-layout sphere written here (always), and
on the real DiLiGenT ball when /work/shared/data/diligent-ball exists (optional)."""

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from capture_fixtures import write_oiio
from ist_addon.capture import load_capture
from ist_addon.normals import gather_samples
from ist_addon.normals import ward as W

ROOT = Path(__file__).resolve().parents[1]
REAL = Path("/work/shared/data/diligent-ball")


def _tool():
    spec = importlib.util.spec_from_file_location("check_normals_real",
                                                  ROOT / "tools" / "check_normals_real.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _sphere_folder(folder, H=36, Wd=44, M=48, seed=0):
    """A DiLiGenT-layout folder: a Ward + Lambert sphere, 16-bit PNGs with a saturated
    highlight, per-image RGB intensities, mask.png, Normal_gt.mat and a perturbed
    'published' Normal_L2."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    r, c = np.mgrid[0:H, 0:Wd]
    R = 0.45 * H
    x, y = (c + 0.5 - Wd / 2) / R, (H / 2 - r - 0.5) / R        # y up, row 0 at the top
    inside = x * x + y * y < 0.92
    n = np.zeros((H, Wd, 3))
    n[..., 0], n[..., 1] = np.where(inside, x, 0), np.where(inside, y, 0)
    n[..., 2] = np.where(inside, np.sqrt(np.clip(1 - x * x - y * y, 0, 1)), 0)
    th = np.radians(rng.uniform(5, 45, M))
    ph = rng.uniform(0, 2 * np.pi, M)
    L = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    E = rng.uniform(0.6, 1.4, (M, 3))
    idx = np.nonzero(inside.reshape(-1))[0]
    B = W.frames_from(n.reshape(-1, 3)[idx])
    wi_l = W.local(B, L)
    wo_l = W.local(B, np.tile([0.0, 0.0, 1.0], (M, 1)))
    f = W.ward_brdf(wi_l, wo_l, np.array([0.6, 0.5, 0.4]), np.array([0.3, 0.3, 0.3]), 0.12, 0.12)
    rad = f * np.maximum(wi_l[..., 2], 0)[..., None]           # (N, M, 3) = pixel / E
    scale = 1.6
    names = []
    for j in range(M):
        img = np.zeros((H * Wd, 3))
        img[idx] = rad[:, j] * E[j] / scale
        code = np.clip(np.round(img * 65535), 0, 65535).astype(np.uint16)
        names.append(f"{j + 1:03d}.png")
        write_oiio(folder / names[-1], code.reshape(H, Wd, 3))
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    np.savetxt(folder / "light_directions.txt", L, fmt="%.6f")
    np.savetxt(folder / "light_intensities.txt", E / scale, fmt="%.8f")
    write_oiio(folder / "mask.png", (inside * 255).astype(np.uint8))
    scipy.io.savemat(folder / "Normal_gt.mat", {"Normal_gt": n})
    tilt = np.radians(2.0)             # a known error: 2 degrees about x
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    l2 = n @ Rx.T
    scipy.io.savemat(folder / "baseline_lambertian_Normal_l2.mat", {"Normal_L2": l2})
    return n, rad, idx, l2


def test_check_on_a_diligent_layout_sphere(tmp_path, capsys):
    folder = tmp_path / "sphere"
    n, rad, idx, l2 = _sphere_folder(folder)
    a, b = n.reshape(-1, 3)[idx], l2.reshape(-1, 3)[idx]
    l2_error = np.degrees(np.arccos(np.clip(np.sum(a * b, 1), -1, 1))).mean()
    cap = load_capture(folder)
    assert cap.layout == "diligent"
    smp = gather_samples(cap)
    np.testing.assert_array_equal(smp.index, idx)
    sat = smp.conf == 0
    assert 0 < sat.mean() < 0.05                               # the highlight clips
    np.testing.assert_allclose(smp.I[~sat], rad[~sat], atol=2e-4)
    assert np.all(smp.I[sat] == 0)
    raw = gather_samples(cap, keep_saturated=True)
    np.testing.assert_array_equal(raw.conf, smp.conf)
    np.testing.assert_allclose(raw.I[~sat], smp.I[~sat], rtol=1e-6)
    E = np.loadtxt(folder / "light_intensities.txt")             # clipped code / intensity
    np.testing.assert_allclose(raw.I[sat], np.broadcast_to(1.0 / E, raw.I.shape)[sat], rtol=1e-6)
    out = _tool().run_check(folder)
    text = capsys.readouterr().out
    for tag in ("(a)", "(b)", "(c)", "benchmark baseline"):
        assert tag in text
    assert abs(out["published_l2"] - l2_error) < 1e-6 and 1.0 < l2_error < 2.0
    assert out["ward"] < 0.3 < out["lambert_all"]
    assert out["pixels"] == idx.size
    # command line: the threshold decides the exit status; a folder without ground truth
    tool = _tool()
    assert tool.main(["--data", str(folder), "--max-ward-error", "0.5"]) == 0
    assert tool.main(["--data", str(folder), "--max-ward-error", "0.0"]) == 1
    (folder / "Normal_gt.mat").unlink()
    assert tool.main(["--data", str(folder)]) == 2
    assert "Normal_gt.mat is missing" in capsys.readouterr().err


@pytest.mark.skipif(not REAL.is_dir(), reason="real DiLiGenT ball not present (optional check)")
def test_real_diligent_ball_ward_fit_beats_the_lambertian_baseline():
    """Runs on a seeded random subsample of 3000 of the ~15,800 masked pixels (all 96
    images) to stay well under a minute; the full run is the tool without --subsample."""
    t0 = time.perf_counter()
    out = _tool().run_check(REAL, subsample=3000, seed=0)
    print(f"real-data check: {time.perf_counter() - t0:.1f} s")
    assert abs(out["published_l2"] - 4.10) < 0.1              # our reading of the data
    assert out["lambert_all"] < 4.5
    assert out["ward"] <= 4.10
