"""terms='auto' (scores.choose_terms, issue 15 section 3): the bi-cross-validated rank at
the noise floor finds the number of materials of synthetic captures. The four captures
are ones where the old held-out elbow rule (SACLS, 20% gain) chose 3, 4, 6 and 5 terms
(bench/bench_terms.py has the full table of 30 cases and the old rule)."""

import numpy as np
import pytest

from ist_addon.capture import load_capture
from ist_addon.decompose import rows_for_fit
from ist_addon.matrix import subsample
from ist_addon.options import DecomposeOptions
from ist_addon.scores import bcv_rms, choose_terms, filled_matrix, smallest_at_floor
from ist_addon.synth import make_capture

LIB = ["red_paper", "gold_foil", "green_ink", "white_card", "retro_tape", "brushed_metal"]


@pytest.mark.parametrize("n, noise, mask, seed", [
    (2, 0.0, "soft", 20),      # the old rule: K=3
    (3, 0.0, "soft", 30),      # K=4
    (4, 0.01, "hard", 41),     # K=6
    (4, 0.01, "soft", 41),     # K=5
])
def test_auto_terms_is_the_number_of_materials(tmp_path, n, noise, mask, seed):
    cap = make_capture(tmp_path / "cap", preset="tiny", size=32, n_images=100, seed=seed,
                       noise=noise, mask_style=mask, materials=LIB[:n])
    opts = DecomposeOptions(max_terms=7)
    sub, _ = subsample(load_capture(cap), n_columns=opts.n_columns, n_rows=100, seed=0)
    V, C = rows_for_fit(sub.V, sub.C, opts.color_on)
    calls = []
    K, scores = choose_terms(V, C, opts, lambda *a: calls.append(a))
    assert K == n
    assert sorted(scores) == list(range(1, 8))
    assert scores[n] < 0.5 * scores[n - 1]          # the n-th material is well above noise
    assert calls[0][0] == "terms" and calls[-1][1] == 1.0


def test_bcv_finds_the_rank_of_a_noisy_low_rank_matrix():
    rng = np.random.default_rng(3)
    W, H = rng.random((600, 4)), rng.random((4, 90))
    V = W @ H + 0.02 * rng.standard_normal((600, 90))
    rms = bcv_rms(V, 7, seed=1)
    assert smallest_at_floor({k: rms[k] for k in range(1, 8)}) == 4
    assert rms[4] < 1.2 * 0.02                       # at the noise floor: the noise itself
    assert rms[3] > 2 * 0.02


def test_smallest_at_floor_takes_the_first_k_near_the_lowest():
    assert smallest_at_floor({1: 1.0, 2: 0.105, 3: 0.1, 4: 0.101}) == 2
    assert smallest_at_floor({1: 1.0, 2: 0.2, 3: 0.1, 4: 0.101}) == 3
    assert smallest_at_floor({1: 0.5, 2: 0.6}) == 1


def test_missing_entries_are_filled_not_read_as_zeros():
    rng = np.random.default_rng(0)
    V = (rng.random((400, 2)) @ rng.random((2, 60))).astype(np.float32)
    V += 0.01 * rng.standard_normal(V.shape).astype(np.float32)
    C = (rng.random(V.shape) > 0.1).astype(np.float32)     # 10% missing, as saturated pixels
    C[:, 5] = 0                                              # a column nobody sees
    V[C == 0] = 0
    F, seen = filled_matrix(V, C, 5)
    assert F.shape == (400, 59) and not seen.all()
    opts = DecomposeOptions(max_terms=5)
    K, scores = choose_terms(V, C, opts, lambda *a: None)
    assert K == 2
    zeros = bcv_rms(V, 5, seed=1)                            # the zeros read as data
    assert smallest_at_floor({k: zeros[k] for k in range(1, 6)}) != 2


def test_sparse_columns_still_give_a_rank():
    """Grid mode on a small capture with per-texel normals: no column is observed in half
    of the rows. The held-out RMS was then computed on no column at all (0 for every K),
    and K=1 was chosen; now the most observed columns are kept and the rank is found."""
    rng = np.random.default_rng(5)
    n, m, k = 200, 50, 3
    V = rng.random((n, k)) @ rng.random((k, m)) + 0.003 * rng.standard_normal((n, m))
    C = (rng.random((n, m)) < 0.4).astype(np.float32)       # each column seen by ~40%
    F, seen = filled_matrix(V, C, 5)
    assert F.shape[1] >= 12 and seen.any(axis=0).all()
    K, scores = choose_terms(V, C, DecomposeOptions(max_terms=5), lambda *a: None)
    assert min(scores.values()) > 0 and K == k
