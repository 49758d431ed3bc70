"""Shade-tree accuracy on the project's own synthetic captures (shade-tree issue).

One 48x48 card capture (4 materials: soft blends, halftoned foil, 1% noise) with 10%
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
    accuracy_main(["--size", "48", "--images", "400", "--out", str(tmp_path)])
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
