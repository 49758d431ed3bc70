"""The terms comparison's held-out half and its findings (issue 15, section 4;
ist_addon/report_terms.py)."""

import numpy as np
import pytest

from ist_addon.report import compare_terms
from ist_addon.report_terms import dominance, findings, heldout_rms, split_columns, split_rows
from ist_addon.synth.generator import make_capture


def test_the_splits_hold_out_whole_cells_and_half_the_texels():
    tr, ho = split_columns(10)
    assert sorted(np.r_[tr, ho].tolist()) == list(range(30))
    assert set((ho // 3).tolist()) == {2, 6} and len(ho) == 6      # every 4th cell, 3 channels
    A, B = split_rows(7)
    assert not set(A) & set(B) and len(A) + len(B) == 7


def test_heldout_rms_predicts_an_exact_rank_k_matrix_and_not_a_rank_k_plus_one():
    rng = np.random.default_rng(0)
    W, H = rng.random((200, 3)), rng.random((3, 60))
    V = W @ H
    C = np.ones_like(V)
    d = np.ones(V.shape[1])
    assert heldout_rms(W, V, C, d, V, nonneg=True) < 1e-9
    assert heldout_rms(W, V, C, d, V, nonneg=False) < 1e-9
    extra = np.outer(rng.random(200), rng.random(60))
    assert heldout_rms(W, V + extra, C, d, V + extra, nonneg=True) > 0.05
    # zero confidence is ignored: garbage there does not move the figure
    Vg, Cg = V.copy(), C.copy()
    Vg[::5, ::7], Cg[::5, ::7] = 1e6, 0.0
    assert heldout_rms(W, Vg, Cg, d, Vg, nonneg=True) < 1e-9


def test_dominance_is_one_for_pure_texels_and_one_over_k_for_even_mixtures():
    assert dominance(np.eye(4)) == pytest.approx(1.0)
    assert dominance(np.full((5, 4), 0.25)) == pytest.approx(0.25)


def _cmp(sacls):
    return {"K": [1, 2, 3], "sacls": sacls, "pca": [1.0, 0.01, 0.005], "nmf": [1.0, 0.012, 0.006],
            "heldout": {"sacls": [0.5, 0.04, 0.03], "pca": [0.5, 0.01, 0.02], "nmf": [0.5, 0.01, 0.01]},
            "dominance": {"sacls": [1.0, 0.9, 0.85], "pca": [1.0, 0.6, 0.5], "nmf": [1.0, 0.6, 0.5]},
            "sacls_objective": [100.0, 50.0, 40.0], "sacls_fit_rms": [0.5, 0.1, 0.08],
            "heldout_cells": 12}


def test_findings_name_the_cost_and_explain_a_rise_only_where_there_is_one():
    said = " ".join(findings(_cmp([1.0, 0.02, 0.05]), 2))
    assert "2.0x PCA's training RMS" in said and "4.0x its error at the 12 held-out cells" in said
    assert "90% of its weights' sum" in said and "60% for PCA" in said
    assert "rises from K = 2 to 3 (0.02 to 0.05)" in said and "objective 50 to 40" in said
    assert "rises" not in " ".join(findings(_cmp([1.0, 0.02, 0.015]), 2))
    assert findings(_cmp([1.0, 0.02, 0.015]), 7) == []              # K not compared


def test_compare_terms_scores_every_method_held_out_and_sacls_objective_never_rises(tmp_path):
    cap = make_capture(tmp_path / "cap", preset="tiny", seed=3)
    cmp = compare_terms(cap, 3, ward=False)
    for m in ("sacls", "pca", "nmf", "kmeans"):
        ho = cmp["heldout"][m]
        assert len(ho) == 3 and all(np.isfinite(ho)) and all(v > 0 for v in ho)
        assert 0.0 < min(cmp["dominance"][m]) <= max(cmp["dominance"][m]) <= 1.0 + 1e-9
    obj = np.array(cmp["sacls_objective"])
    assert np.all(np.diff(obj) <= 1e-9 * obj[:-1])
    assert cmp["heldout_cells"] * 4 <= cmp["cells"] + 3
    # one material cannot predict the unseen cells of two
    assert cmp["heldout"]["nmf"][0] > 1.5 * cmp["heldout"]["nmf"][-1]
