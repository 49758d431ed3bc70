"""The terms comparison's held-out half: what each method predicts at cells it never saw.

Every method (SACLS, PCA, NMF, k-means with re-projection) is fitted to the subsampled
matrix of Section 4.4.2 without every HELD_EVERY-th cell (an image, or a grid cell in
grid mode; all three colour columns). Its training RMS is on the cells it was fitted
to. For the held-out cells, the basis values are solved from half of the texels (rows
B) with their weights W fixed, and the other half (rows A) is predicted: the RMS there
is the error at directions the fit never saw, on texels whose held-out values were not
used either (a bi-cross-validation split, as scores.choose_terms).
"""

import numpy as np
from scipy.optimize import nnls

HELD_EVERY = 4      # every 4th cell of the matrix is left out of every fit


def split_columns(n_cells: int, every: int = HELD_EVERY) -> tuple[np.ndarray, np.ndarray]:
    """(training columns, held-out columns) of a matrix whose column j is cell j // 3."""
    held_cell = (np.arange(n_cells) % every) == every // 2
    col = np.repeat(held_cell, 3)
    return np.nonzero(~col)[0], np.nonzero(col)[0]


def split_rows(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows A, rows B): the texels scored, and the texels the held-out H is solved from."""
    i = np.arange(n)
    return i[0::2], i[1::2]


def held_bases(W_B: np.ndarray, V_B: np.ndarray, C_B: np.ndarray, nonneg: bool) -> np.ndarray:
    """H (K, m) of the held-out columns from rows B, W fixed: per column the
    confidence-weighted least squares, non-negative for the methods whose H is."""
    K, m = W_B.shape[1], V_B.shape[1]
    H = np.zeros((K, m))
    for j in range(m):
        s = np.sqrt(C_B[:, j].astype(np.float64))
        A, b = W_B.astype(np.float64) * s[:, None], V_B[:, j].astype(np.float64) * s
        if not np.any(s):
            continue
        H[:, j] = nnls(A, b)[0] if nonneg else np.linalg.lstsq(A, b, rcond=None)[0]
    return H


def heldout_rms(W: np.ndarray, Vn_held: np.ndarray, C_held: np.ndarray, d_held: np.ndarray,
                V_held: np.ndarray, nonneg: bool) -> float:
    """Confidence-weighted RMS (V's units) at the held-out columns of rows A, predicted
    by W_A and the held-out H solved from rows B (Vn: the column-scaled matrix, V = Vn d)."""
    A, B = split_rows(W.shape[0])
    H = held_bases(W[B], Vn_held[B], C_held[B], nonneg)
    pred = (W[A].astype(np.float64) @ H) * d_held
    C = C_held[A].astype(np.float64)
    r = pred - V_held[A]
    return float(np.sqrt(np.sum(C * r * r) / max(C.sum(), 1e-300)))


def fit_rms(f, Vn: np.ndarray, C: np.ndarray) -> float:
    """The confidence-weighted RMS of W H against the column-scaled matrix: the residual
    in the units SACLS fits (decompose.rows_for_fit scales every column to unit RMS)."""
    r = np.asarray(Vn, np.float64) - f.W.astype(np.float64) @ f.H
    return float(np.sqrt(np.sum(C * r * r) / max(float(C.sum()), 1e-300)))


def dominance(W: np.ndarray) -> float:
    """Mean over texels of the largest |weight| / the sum of |weights|: 1 when every texel
    is one basis, 1/K when it mixes all K equally."""
    a = np.abs(np.asarray(W, np.float64))
    return float(np.mean(a.max(axis=1) / np.maximum(a.sum(axis=1), 1e-300)))


def findings(cmp: dict, K: int) -> list[str]:
    """Sentences for the report, from the figures of compare_terms: what the constraints
    cost at the tree's K in training RMS and on the held-out cells, and why SACLS's RMS
    may rise with K while what it minimises falls."""
    Ks, ho = cmp["K"], cmp.get("heldout") or {}
    if K not in Ks or not ho:
        return []
    i = Ks.index(K)
    best = min(("pca", "nmf"), key=lambda m: cmp[m][i])
    s_tr, b_tr, s_ho, b_ho = cmp["sacls"][i], cmp[best][i], ho["sacls"][i], ho[best][i]
    name = best.upper()
    out = [f"At this tree's K = {K}, the SACLS constraints (sparse weights that sum to one, "
           f"Section 4.2.2) cost {s_tr / b_tr:.1f}x {name}'s training RMS ({s_tr:.3g} against "
           f"{b_tr:.3g}) and {s_ho / b_ho:.1f}x its error at the {cmp.get('heldout_cells', '?')} "
           f"held-out cells ({s_ho:.3g} against {b_ho:.3g})."]
    if s_ho <= b_ho:
        out.append("On the held-out cells they buy a lower error than the unconstrained fits.")
    else:
        dom = cmp.get("dominance") or {}
        what = ""
        if "sacls" in dom and best in dom:
            what = (f" (a texel's largest weight is {dom['sacls'][i]:.0%} of its weights' sum on "
                    f"average, against {dom[best][i]:.0%} for {name})")
        out.append(f"They do not buy a lower error on these matrix entries; they buy weights that "
                   f"are materials{what}, which is what makes the tree's maps editable. For how "
                   f"well the tree itself predicts unseen directions, run "
                   f"`python -m ist_addon heldout`.")
    rises = [j for j in range(1, len(Ks)) if cmp["sacls"][j] > cmp["sacls"][j - 1]]
    obj, fr = cmp.get("sacls_objective"), cmp.get("sacls_fit_rms")
    if rises and obj and fr:
        j = rises[0]
        out.append(
            f"SACLS's RMS rises from K = {Ks[j - 1]} to {Ks[j]} ({cmp['sacls'][j - 1]:.3g} to "
            f"{cmp['sacls'][j]:.3g}) while what it minimises falls: its objective "
            f"{obj[j - 1]:.4g} to {obj[j]:.4g}, its residual in the column-scaled units it fits "
            f"{fr[j - 1]:.3g} to {fr[j]:.3g}. Every column is scaled to unit RMS before the fit "
            "and the sparsity term keeps each texel to one dominant basis, so a term that splits "
            "a material lowers the error of the many dim cells and can raise it at a few bright "
            "highlight cells, which dominate the RMS in f_r units.")
    return out
