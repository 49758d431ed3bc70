"""tools/check_normals_real.py: on a DiLiGenT-layout sphere written here (always), and
on the real DiLiGenT ball when /work/shared/data/diligent-ball exists (optional)."""

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest

from capture_fixtures import write_diligent_sphere as _sphere_folder
from ist_addon.capture import load_capture
from ist_addon.normals import gather_samples

ROOT = Path(__file__).resolve().parents[1]
REAL = Path("/work/shared/data/diligent-ball")


def _tool():
    spec = importlib.util.spec_from_file_location("check_normals_real",
                                                  ROOT / "tools" / "check_normals_real.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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
