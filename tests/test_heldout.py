"""`heldout CAPTURE --every N` (heldout.py, heldout_cmd.py) and the interpolation oracle
(oracle.py) on a small noise-free synth capture (issue 15, section 2)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ist_addon.capture import load_capture, read_image
from ist_addon.heldout import brightest, image_sums, split, valid_pixels
from ist_addon.oracle import InterpolationOracle, unmix

ROOT = Path(__file__).resolve().parents[1]
EVERY = 6


def cli(*args):
    return subprocess.run([sys.executable, "-m", "ist_addon", *map(str, args)], cwd=ROOT, text=True,
                          capture_output=True, timeout=900)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """16x16, 60 images, no noise; entry 0 (held out) is a copy of entry 1 (training)."""
    cap = tmp_path_factory.mktemp("heldout") / "cap"
    p = cli("synth", "--preset", "demo", "--size", "16", "--images", "60", "--noise", "0",
            "-o", cap, "--quiet", "--force")
    assert p.returncode == 0, p.stderr
    doc = json.loads((cap / "capture.json").read_text())
    first, second = doc["images"][0], doc["images"][1]
    shutil.copyfile(cap / second["file"], cap / first["file"])
    doc["images"][0] = dict(second, file=first["file"])
    (cap / "capture.json").write_text(json.dumps(doc))
    return cap


@pytest.fixture(scope="module")
def run(synth, tmp_path_factory):
    out = tmp_path_factory.mktemp("heldout_json") / "f.json"
    p = cli("heldout", synth, "--every", EVERY, "--terms", "3", "--no-pbr", "--oracle",
            "--json", out, "--progress", "none")
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout, json.loads(out.read_text())


def test_command_prints_the_table_and_writes_json(run):
    text, doc = run
    assert doc["n_heldout"] == 10 and doc["n_train"] == 50 and doc["every"] == EVERY
    assert doc["oracle_source"] == "analytic"
    for name in ("tree", "oracle"):
        m = doc["models"][name]
        assert [im["index"] for im in m["images"]] == list(range(0, 60, EVERY))
        assert np.isfinite(m["relative"]) and m["relative"] > 0
        assert 0 <= m["bright_share"] <= 1
    assert "overall" in text and "oracle rel" in text and "top 2%" in text


def test_the_1d_tree_predicts_better_than_half_the_oracle(run):
    """Issue 15's goal on this sparse capture (50 training images): the 1D tree (the
    default level) at most half the interpolation oracle, overall. Before the weakly seen
    factor entries were filled (levels.fill_weak) it was 2.7 against the oracle's 0.57;
    then 0.229, and 0.160 since the 1D factors are refitted on the table (backfit.py)."""
    _, doc = run
    tree, oracle = doc["models"]["tree"]["relative"], doc["models"]["oracle"]["relative"]
    print(f"\n[heldout] 1d tree {tree:.3f}, oracle {oracle:.3f}")
    assert doc["level"] == "1d" and tree <= 0.5 * oracle


def _direct(capture, entry, pred):
    """Relative RMS of pred on the unsaturated mask pixels, and on the brightest 2% by mean RGB."""
    photo, valid = read_image(capture, entry)
    photo = photo.astype(np.float64)
    ok = valid.all(-1) & capture.mask
    d2, p2 = (pred - photo) ** 2, photo ** 2
    lum = np.where(ok, photo.mean(-1), -np.inf).ravel()
    k = int(np.ceil(0.02 * ok.sum()))
    top = np.zeros(ok.size, bool)
    top[np.argsort(-lum)[:k]] = True
    top = top.reshape(ok.shape)
    return np.sqrt(d2[ok].sum() / p2[ok].sum()), np.sqrt(d2[top].sum() / p2[top].sum())


def test_per_image_figures_match_a_direct_computation(synth, run):
    _, doc = run
    capture = load_capture(synth)
    train, held = split(capture, EVERY)
    oracle = InterpolationOracle(capture, train.entries)
    e = held[3]
    rel, top = _direct(capture, e, oracle.predict(e))
    got = doc["models"]["oracle"]["images"][3]
    assert got["index"] == e.index
    assert got["relative"] == pytest.approx(rel, rel=1e-9)
    assert got["bright_relative"] == pytest.approx(top, rel=1e-9)


def test_oracle_is_exact_at_a_training_direction(synth, run):
    """Held-out entry 0 is a copy of training entry 1: interpolation returns the truth."""
    _, doc = run
    assert doc["models"]["oracle"]["images"][0]["relative"] < 1e-5
    assert doc["models"]["oracle"]["relative"] > 1e-3        # but not elsewhere


def test_unmixed_values_equal_the_analytic_ones(synth):
    capture = load_capture(synth)
    train, _ = split(capture, EVERY)
    oracle = InterpolationOracle(capture, train.entries)
    got = unmix(capture, train.entries[:8], oracle.masks)
    np.testing.assert_allclose(got, oracle.rho[:8], rtol=1e-4, atol=1e-6)


def test_brightest_two_percent_are_the_brightest_valid_pixels():
    rng = np.random.default_rng(0)
    H = W = 20
    photo = rng.uniform(0.0, 1.0, (H, W, 3))
    valid = np.ones((H, W, 3), bool)
    mask = np.ones((H, W), bool)
    photo[0, 0] = 9.0
    valid[0, 0, 1] = False              # saturated: never counted, however bright
    photo[1, 1] = 8.0
    mask[1, 1] = False                  # outside the mask
    photo[2, 2], photo[3, 3] = 7.0, 6.0
    ok = valid.all(-1) & mask
    top = brightest(photo, ok)
    lum = photo.mean(-1)
    assert top.sum() == int(np.ceil(0.02 * ok.sum())) == 8
    assert not top[0, 0] and not top[1, 1] and top[2, 2] and top[3, 3]
    assert lum[top].min() >= lum[ok & ~top].max()
    pred = photo + 0.1
    s = image_sums(photo, pred, ok, top)
    assert s.bsq == pytest.approx(0.01 * 3 * 8)
    assert s.bref == pytest.approx((photo[top] ** 2).sum())


def test_valid_pixels_need_every_channel_and_the_mask():
    class C:
        mask = np.array([[True, False]])
    valid = np.array([[[True, True, False], [True, True, True]]])
    assert valid_pixels(C, valid).tolist() == [[False, False]]


@pytest.mark.parametrize("args,needle", [
    (("--every", "1"), "--every must be a whole number >= 2"),
    (("--every", "61"), "more than its 60 images"),
])
def test_bad_every_exits_2_with_one_message(synth, args, needle):
    p = cli("heldout", synth, *args, "--progress", "none")
    assert p.returncode == 2
    assert p.stderr.count("error:") == 1 and needle in p.stderr, p.stderr


def test_oracle_without_truth_exits_2(synth, tmp_path):
    cap = tmp_path / "cap"
    shutil.copytree(synth, cap)
    shutil.rmtree(cap / "truth")
    p = cli("heldout", cap, "--every", "6", "--oracle", "--progress", "none")
    assert p.returncode == 2
    assert p.stderr.count("error:") == 1 and "no ground truth" in p.stderr, p.stderr
    assert p.stderr.strip().startswith("error:")
