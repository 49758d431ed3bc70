"""tools/roundtrip.py: virtual capture -> decompose -> node tree -> Cycles at held-out
directions, against Cycles renders of the original material (issue 7, item 5).

One real run in a fresh Python process with bpy: 24x24 texels, a 12 x 24 = 288-shot
training plan, a 4 x 4 = 16-shot held-out plan (other views, other lights), 2 Cycles
samples, seed 0, K = 3, level 1d. The thresholds sit above what that run measured
(`python tools/roundtrip.py --json F`, bpy 5.0.1), with margin:

    figure                                         measured   gate
    1d node tree vs original, relative RMS         0.057      < 0.1
    1d node tree, median over shots of rel. RMS    0.064      < 0.12
    1d node tree, worst shot                       0.469      < 0.5
    tabular (numpy relight), relative RMS          0.119      < 0.2
    tabular (numpy relight), median over shots     0.052      < 0.1
    1d relative RMS below the tabular level's      0.057 < 0.119
    node-tree render vs numpy relight, relative    0.0002     < 0.02
    per-texel Lambert fit (context): relative      0.806      1d below it
                                     median        2.29       1d median < 1/5 of it
    separation, mean matched correlation           0.998      > 0.98  (each > 0.97)

The overall RMS is dominated by the few held-out shots near the mirror direction: 288
directions sample the glaze's and the brass's highlights sparsely (per shot up to 1.7 for
the 1D curves before backfit.py, 0.47 now); that is why the median over shots and the
worst shot are gated as well.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from blender_driver import NEEDS_BPY, run_tool  # noqa: E402
from ist_addon.imageio import read_pixels  # noqa: E402

pytestmark = NEEDS_BPY
ARGS = ["--size", 24, "--views", 12, "--lights", 24, "--holdout-views", 4,
        "--holdout-lights", 4, "--samples", 2, "--seed", 0, "--terms", 3, "--levels", "1d"]


def roundtrip(*args, timeout=240):
    return run_tool("roundtrip.py", *args, timeout=timeout)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    base = tmp_path_factory.mktemp("roundtrip")
    proc = roundtrip(*ARGS, "--work", base / "work", "--json", base / "figures.json", "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    print("\n" + proc.stdout)
    return base / "work", json.loads((base / "figures.json").read_text()), proc.stdout


def _rms(a, b=None):
    d = np.asarray(a, np.float64) - (0.0 if b is None else np.asarray(b, np.float64))
    return float(np.sqrt(np.mean(d * d)))


def _images(folder, n):
    return np.stack([read_pixels(Path(folder) / f"{i:04d}.exr").rgb for i in range(n)]).astype(np.float64)


def test_heldout_directions_are_not_in_the_capture(result):
    work, fig, _ = result
    train = json.loads((work / "capture" / "capture.json").read_text())["images"]
    held = json.loads((work / "reference" / "capture.json").read_text())["images"]
    assert len(train) == 288 and len(held) == 16 == fig["config"]["heldout_shots"]
    tl = np.array([e["light"]["direction"] for e in train])
    tv = np.array([e["view"]["direction"] for e in train])
    for e in held:
        l, v = np.array(e["light"]["direction"]), np.array(e["view"]["direction"])
        d = np.maximum(np.degrees(np.arccos(np.clip(tl @ l, -1, 1))),
                       np.degrees(np.arccos(np.clip(tv @ v, -1, 1))))
        assert d.min() > 2.0
    # Held-out views are new camera directions, not new lights for the training cameras.
    views = {tuple(np.round(v, 6)) for v in tv}
    assert not any(tuple(np.round(e["view"]["direction"], 6)) in views for e in held)
    # The reference is the original material: same procedural sample, same truth masks.
    for k in range(3):
        a = read_pixels(work / "capture" / "truth" / "masks" / f"{k:02d}.exr").rgb
        b = read_pixels(work / "reference" / "truth" / "masks" / f"{k:02d}.exr").rgb
        assert np.array_equal(a, b)


def test_reported_rms_is_recomputed_from_the_renders(result):
    work, fig, stdout = result
    n = fig["config"]["heldout_shots"]
    ref = _images(work / "reference" / "images", n)
    got = _images(work / "tree-1d", n)
    d = fig["levels"]["1d"]
    assert d["source"].startswith("Cycles")
    assert np.isclose(_rms(got, ref), d["rms"], rtol=1e-4)
    assert np.isclose(_rms(got, ref) / _rms(ref), d["relative"], rtol=1e-4)
    assert np.isclose(_rms(ref), fig["reference_rms"], rtol=1e-4)
    assert f"relative {d['relative']:.4f}" in stdout
    # The figure depends on the directions: against the references of other held-out
    # shots (rolled by one) the same renders are far worse.
    wrong = _rms(got, np.roll(ref, 1, axis=0)) / _rms(ref)
    print(f"1d relative RMS {d['relative']:.3f}; against mismatched references {wrong:.3f}")
    assert wrong > 1.5 * d["relative"]


def test_heldout_error_bounds(result):
    _, fig, _ = result
    lv = fig["levels"]
    print(json.dumps({k: {x: v[x] for x in ("rms", "relative", "median_shot_relative")}
                      for k, v in lv.items()}, indent=1))
    # Measured (24x24, 288 shots, seed 0): tabular 0.119 (median shot 0.051), 1D 0.057
    # (median 0.064, worst shot 0.469); 1D 0.163 (median 0.074) before the 1D factors were
    # refitted together on the table (backfit.py). With the old default mu = 10 tabular and
    # 1D were 0.866 and 0.545: the shrunken weights let the brass highlight leak into the
    # other bases (options.py, mu).
    assert lv["tabular"]["relative"] < 0.2
    assert lv["1d"]["relative"] < 0.1
    assert lv["1d"]["median_shot_relative"] < 0.12
    assert max(lv["1d"]["per_shot_relative"]) < 0.5          # issue 15's "no shot above 0.5"
    assert lv["tabular"]["median_shot_relative"] < 0.1
    # the 1D curves, refitted on the table, predict better than the table itself
    assert lv["1d"]["relative"] < lv["tabular"]["relative"]
    # The tree beats a per-texel Lambertian fit to the same training shots.
    lam = fig["lambert_baseline"]
    assert lv["1d"]["relative"] < lam["relative"]
    assert lv["1d"]["median_shot_relative"] < lam["median_shot_relative"] / 5
    # Blender's node tree is the numpy tree, at oblique views too.
    assert lv["1d"]["nodes_vs_numpy_relative"] < 0.02
    assert abs(lv["1d"]["numpy_relight"]["relative"] - lv["1d"]["relative"]) < 0.02


def test_the_tree_predicts_better_than_half_the_interpolation_oracle(result):
    """Issue 15's yardstick on this capture: interpolation of the true BRDF values at the
    training directions, mixed by the true masks (ist_addon.oracle, unmixed from the
    gantry's photographs), scored beside the 1D tree on the same held-out references and
    pixels (heldout.score). Measured: tree 0.057 (0.163 before backfit.py), oracle 0.621."""
    from ist_addon.capture import load_capture
    from ist_addon.geometry import texel_positions
    from ist_addon.heldout import score
    from ist_addon.istfile import load_tree
    from ist_addon.oracle import InterpolationOracle
    from ist_addon.relight import relight
    work, _, _ = result
    cap, ref = load_capture(work / "capture"), load_capture(work / "reference")
    tree = load_tree(work / "tree-1d.ist")
    pos = texel_positions(ref).reshape(-1, 3)
    figs = score(ref, ref.entries, {
        "tree": lambda e: relight(tree, e.light, e.view, e.intensity, positions=pos),
        "oracle": InterpolationOracle(cap, cap.entries).predict})
    t, o = figs["tree"]["relative"], figs["oracle"]["relative"]
    print(f"\n[roundtrip] held-out: 1d tree {t:.3f}, interpolation oracle {o:.3f}")
    assert t <= 0.5 * o


def test_weights_separate_the_true_masks(result):
    _, fig, _ = result
    s = fig["separation"]
    assert s["terms"] == 3 and len(s["per_mask"]) == 3
    assert sorted(m["weight"] for m in s["per_mask"]) == [0, 1, 2]
    assert s["mean"] > 0.98
    assert all(m["r"] > 0.97 for m in s["per_mask"])


def test_separation_matches_accuracy_tree(result):
    """The per-mask matching is tools/accuracy_tree.separation's criterion."""
    work, fig, _ = result
    sys.path.insert(0, str(ROOT / "tools"))
    from accuracy_tree import separation
    from ist_addon.istfile import load_tree
    tree = load_tree(work / "tree-1d.ist")
    truth = np.stack([read_pixels(work / "capture" / "truth" / "masks" / f"{k:02d}.exr").rgb[..., 0]
                      for k in range(3)])
    assert np.isclose(separation(tree.weights[..., 0], truth), fig["separation"]["mean"], atol=1e-9)


@pytest.mark.parametrize("args, message", [
    (["--levels", "tabular"], "--levels takes 1d and/or 2d"),
    (["--min-holdout-deg", "80"], "from a training shot"),
    (["--size", "0"], "--size must be >= 1"),
])
def test_bad_input_is_one_line(tmp_path, args, message):
    proc = roundtrip("--views", 2, "--lights", 4, "--work", tmp_path / "w", *args, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "w" / "capture").exists()
