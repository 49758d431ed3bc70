"""report TREE.ist: an HTML page with PNG figures of a shade tree (Sections 6, 7).

Figures: a contact sheet of the weight maps; the 1D curves; a lit sphere of each basis
BRDF; the RMS at each level (as Fig. 19); and, when the capture is at hand, RMS against
the number of terms for SACLS, PCA, NMF and k-means with re-projection (as Fig. 8) and
for the Ward baselines of Figs. 16-17 (report_ward.py: a Ward fit per texel, Ward fits
clustered with k-means), all on the same entries of the subsampled reflectance matrix
of Section 4.4.2 in f_r units; and the Section 5 normal refinement's iterations and
error trace when tree.errors has them.
"""

import html
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .errors import ISTError


def add_arguments(p):
    p.add_argument("tree", help="the .ist folder")
    p.add_argument("-o", "--out", help="report folder (default: TREE.ist/report)")
    p.add_argument("--capture", help="capture for the terms comparison (default: the tree's own, if present)")
    p.add_argument("--max-terms", type=int, default=5, dest="max_terms")
    p.add_argument("--no-compare", action="store_true", help="skip the SACLS/PCA/NMF/k-means comparison")
    p.add_argument("--no-ward", action="store_true", help="skip the Ward baselines (Figs. 16-17) in the comparison")


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    fig.savefig(path, dpi=90, bbox_inches="tight")
    _plt().close(fig)


def weights_sheet(tree, path):
    plt = _plt()
    K = tree.n_terms
    fig, axes = plt.subplots(1, K, figsize=(2.6 * K, 2.8), squeeze=False)
    for t, ax in enumerate(axes[0]):
        w = tree.weights[t]
        img = w[..., 0] if w.shape[-1] == 1 else np.clip(w / max(w.max(), 1e-12), 0, 1)
        ax.imshow(img, cmap="gray" if w.shape[-1] == 1 else None, vmin=0, vmax=max(float(w.max()), 1e-12))
        ax.set_title(f"T{t} (weights/{t:02d}.exr)", fontsize=8)
        ax.axis("off")
    _save(fig, path)


def curves_plot(tree, path):
    plt = _plt()
    from .evaluate import hsv_to_rgb
    rows = [(b, l, term) for b, basis in enumerate(tree.bases) for l, term in enumerate(basis.terms)]
    curves = [(b, l, term, leaf) for b, l, term in rows for leaf in term.leaves if leaf.is_curve]
    if not curves:
        return False
    n = len(curves)
    cols = min(4, n)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(3.2 * cols, 2.4 * ((n + cols - 1) // cols)),
                             squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (b, l, term, leaf) in zip(axes.ravel(), curves):
        ax.axis("on")
        x = np.degrees(leaf.coords[0])
        y = hsv_to_rgb(leaf.values) if leaf.space == "hsv" else leaf.values
        colors = ["r", "g", "b"] if y.shape[-1] == 3 else ["k"]
        for c in range(y.shape[-1]):
            ax.plot(x, y[:, c], colors[c], lw=1)
        ax.set_title(f"basis {b} {term.kind}: {leaf.role or leaf.axes[0]}", fontsize=8)
        ax.set_xlabel(f"{leaf.axes[0]} (deg)", fontsize=7)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    _save(fig, path)
    return True


def lit_spheres(tree, path, size=96, light=(-0.4, 0.5, 0.77)):
    """Each basis BRDF on a sphere seen from +z under one distant light (radiance f cos)."""
    plt = _plt()
    from .evaluate import eval_basis, half_diff_coords
    from .rusink import to_frame
    y, x = np.mgrid[1:-1:size * 1j, -1:1:size * 1j]
    r2 = x * x + y * y
    inside = r2 < 1
    n = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, 1))], -1)[inside]
    t = np.cross([0.0, 1.0, 0.0], n)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
    L = np.asarray(light) / np.linalg.norm(light)
    wi = to_frame(np.broadcast_to(L, n.shape), n, t)
    wo = to_frame(np.broadcast_to([0.0, 0.0, 1.0], n.shape), n, t)
    coords = half_diff_coords(wi, wo)
    K = tree.n_terms
    fig, axes = plt.subplots(1, K, figsize=(2.2 * K, 2.4), squeeze=False)
    for b, ax in enumerate(axes[0]):
        rho = np.broadcast_to(eval_basis(tree.bases[b], coords), (len(n), 3))
        rad = rho * np.clip(wi[:, 2], 0, None)[:, None] * ((wi[:, 2] > 0) & (wo[:, 2] > 0))[:, None]
        img = np.zeros((size, size, 3))
        img[inside] = rad
        img = img / (1 + img)                                  # Reinhard, then display gamma
        ax.imshow(np.clip(img, 0, 1) ** (1 / 2.2))
        ax.set_title(f"basis {b}", fontsize=8)
        ax.axis("off")
    _save(fig, path)


def levels_plot(tree, path):
    plt = _plt()
    levels = (tree.errors or {}).get("levels") or {}
    if not levels:
        return False
    fig, ax = plt.subplots(figsize=(3.6, 2.6))
    names = list(levels)
    ax.bar(names, [levels[k]["rms"] for k in names], color="#4477aa")
    ax.set_ylabel("cosine-weighted RMS")
    ax.set_title("error at each level (Fig. 19)", fontsize=9)
    _save(fig, path)
    return True


COMPARE_ROWS = 4096     # texels (matrix rows) every method is fitted and scored on

RMS_CAPTION = ("RMS of f_r (1/sr), confidence-weighted, on the same entries for every curve: "
               "{rows} texels x {cells} {what} x RGB of the subsampled reflectance matrix "
               "(Section 4.4.2). SACLS, PCA, NMF and k-means fit the column-normalized matrix "
               "and are scaled back; only SACLS weights its fit by the confidence.")
WARD_CAPTION = (" The Ward fits (Ward + Lambert with a free frame per texel, Section 5; one "
                "per texel: a line, as it does not depend on K) use every image of those "
                "texels and are evaluated at the same cells{phi}; Ward + k-means clusters "
                "them into K materials.")


def compare_terms(capture_path, max_terms, seed=0, normals=None, tangents=None, ward=True):
    """RMS against K of SACLS, PCA, NMF, k-means re-projection (Fig. 8) and of the Ward
    baselines of Figs. 16-17 (report_ward), all on the same matrix entries.

    With a Tree 3 tree's normals (and tangents) the matrix is built in those per-texel
    frames on the isotropic grid, as decompose does; otherwise as decompose's default.
    """
    from .capture import load_capture
    from .decompose import Options
    from .factor import kmeans_reproject, nmf, pca, sacls
    from .matrix import subsample
    from .report_ward import column_scale, matrix_rms, ward_curves
    cap = load_capture(capture_path)
    sub, _ = subsample(cap, n_rows=1, seed=seed, mode="grid" if normals is not None else "auto",
                       normals=normals, tangents=tangents)
    rows = np.arange(sub.V.shape[0])
    if len(rows) > COMPARE_ROWS:
        rows = np.sort(np.random.default_rng(seed).choice(len(rows), COMPARE_ROWS, replace=False))
    V, C = sub.V[rows].astype(np.float64), sub.C[rows]
    d = column_scale(V, C)
    Vn = (V / d).astype(np.float32)
    o = Options()
    rms = lambda f: matrix_rms((f.W.astype(np.float64) @ f.H) * d, V, C)
    out = {"K": list(range(1, max_terms + 1)), "sacls": [], "pca": [], "nmf": [], "kmeans": [],
           "rows": int(len(rows)), "cells": int(len(sub.cells)), "mode": sub.mode,
           "units": "f_r (1/sr), confidence-weighted RMS"}
    for K in out["K"]:
        out["sacls"].append(rms(sacls(Vn, K, o.lam, o.mu, C=C, seed=seed)))
        out["pca"].append(rms(pca(Vn, K)))
        out["nmf"].append(rms(nmf(Vn, K, seed=seed)))
        out["kmeans"].append(rms(kmeans_reproject(Vn, K, seed=seed)))
    if ward:
        out.update(ward_curves(cap, sub, rows, V, C, max_terms, seed, normals, tangents))
    return out


def terms_caption(cmp):
    grid = cmp["mode"] == "grid"
    text = RMS_CAPTION.format(rows=cmp["rows"], cells=cmp["cells"],
                              what="grid cells" if grid else "images")
    if "ward_texel" in cmp:
        text += WARD_CAPTION.format(phi=", averaged over 8 phi_h per cell" if grid else "")
    return text


def terms_plot(cmp, path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.4, 3.0))
    for name, style in (("sacls", "o-"), ("pca", "s--"), ("nmf", "^-."), ("kmeans", "x:")):
        ax.plot(cmp["K"], cmp[name], style, label=name.upper() if name != "kmeans" else "k-means")
    if "ward_texel" in cmp:
        ax.axhline(cmp["ward_texel"], color="k", lw=1, ls="--", label="Ward per texel")
        ax.plot(cmp["K"], cmp["ward_kmeans"], "d-", color="#aa3377", label="Ward + k-means")
    ax.set_xticks(cmp["K"])
    ax.set_xlabel("number of terms K (clusters for Ward + k-means)")
    ax.set_ylabel("RMS of f_r (1/sr)")
    ax.set_title("RMS against terms (Figs. 8, 16-17)", fontsize=9)
    ax.legend(fontsize=7)
    _save(fig, path)


def normals_html(rec, path):
    """tree.errors['normals'] (Section 5 alternation): iterations and the error trace."""
    trace = [float(v) for v in rec.get("trace", []) if isinstance(v, (int, float))]
    if len(trace) >= 2:
        plt = _plt()
        fig, ax = plt.subplots(figsize=(3.6, 2.4))
        ax.plot(range(len(trace)), trace, "o-")
        ax.set_xlabel("iteration (0 = Ward-fit frames)")
        ax.set_ylabel("error")
        ax.set_title("normal/tangent refinement (Section 5)", fontsize=9)
        _save(fig, path)
    rows = "".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(json.dumps(rec[k], default=str))}</td></tr>"
                   for k in ("iterations", "init", "kept", "refined", "tol", "error") if k in rec)
    part = ("<h2>Normals and tangents (Section 5)</h2>"
            f"<p>{html.escape(str(rec.get('iterations', '?')))} iterations after the "
            f"{html.escape(str(rec.get('init', '?')))} initialization; error trace: "
            f"{html.escape(' -> '.join(f'{v:.5g}' for v in trace))}</p>"
            f"<table border=1>{rows}</table>")
    return part + ('<img src="normals.png">' if len(trace) >= 2 else "")


def _terms_table(cmp):
    names = [n for n in ("sacls", "pca", "nmf", "kmeans", "ward_kmeans") if n in cmp]
    head = "".join(f"<th>{n}</th>" for n in names)
    if "ward_texel" in cmp:
        head += "<th>ward_texel</th>"
    body = ""
    for i, K in enumerate(cmp["K"]):
        cells = "".join(f"<td>{cmp[n][i]:.5g}</td>" for n in names)
        if "ward_texel" in cmp:
            cells += f"<td>{cmp['ward_texel']:.5g}</td>"
        body += f"<tr><td>{K}</td>{cells}</tr>"
    return f"<table border=1><tr><th>K</th>{head}</tr>{body}</table>"


def write_report(tree, out, capture=None, max_terms=5, compare=True, ward=True):
    """Write the report folder atomically; returns the path of index.html."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        parts = [f"<h1>Shade tree: {tree.n_terms} terms, level {tree.level}</h1>"]
        weights_sheet(tree, tmp / "weights.png")
        parts.append('<h2>Blending weights</h2><img src="weights.png">')
        lit_spheres(tree, tmp / "spheres.png")
        parts.append('<h2>Basis BRDFs (lit spheres)</h2><img src="spheres.png">')
        if curves_plot(tree, tmp / "curves.png"):
            parts.append('<h2>Curves</h2><img src="curves.png">')
        if levels_plot(tree, tmp / "levels.png"):
            rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v['rms']:.5g}</td><td>{v['relative']:.4f}</td></tr>"
                           for k, v in tree.errors["levels"].items())
            parts.append('<h2>Error at each level</h2><img src="levels.png"><table border=1>'
                         f"<tr><th>level</th><th>RMS</th><th>relative</th></tr>{rows}</table>")
        if isinstance((tree.errors or {}).get("normals"), dict):
            parts.append(normals_html(tree.errors["normals"], tmp / "normals.png"))
        if compare and capture is not None:
            cmp = compare_terms(capture, max_terms, normals=tree.normals, tangents=tree.tangents,
                                ward=ward)
            terms_plot(cmp, tmp / "terms.png")
            (tmp / "terms.json").write_text(json.dumps(cmp, indent=1))
            parts.append('<h2>SACLS against PCA, NMF, k-means, a Ward fit per texel and '
                         'Ward + k-means (Figs. 8, 16-17)</h2>'
                         f'<img src="terms.png"><p>{html.escape(terms_caption(cmp))}</p>'
                         + _terms_table(cmp))
        opts = html.escape(json.dumps(tree.options, indent=1, default=str))
        prov = html.escape(json.dumps(tree.provenance, indent=1, default=str))
        parts.append(f"<h2>Options</h2><pre>{opts}</pre><h2>Provenance</h2><pre>{prov}</pre>")
        (tmp / "index.html").write_text("<!doctype html><meta charset=utf-8><title>IST report</title>"
                                        "<body style='font-family:sans-serif'>" + "\n".join(parts))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / "index.html"


def run(args):
    from .istfile import load_tree
    tree = load_tree(args.tree)
    out = Path(args.out) if args.out else Path(args.tree) / "report"
    if out.exists() and not (out / "index.html").is_file():
        raise ISTError(f"{out}: exists and is not a report; refusing to replace it")
    capture = args.capture or tree.provenance.get("capture")
    if capture and not Path(capture).exists():
        print(f"note: capture {capture} not found; skipping the terms comparison")
        capture = None
    index = write_report(tree, out, capture, args.max_terms, compare=not args.no_compare,
                         ward=not getattr(args, "no_ward", False))
    print(f"wrote {index}")
    return 0
