"""The report's matplotlib figures: weight maps with a colour scale, the 1D curves of
each basis (Section 4.3), the error at each level (Fig. 19), RMS against the number of
terms (Figs. 8, 16-17) and the Section 5 normal refinement trace.

Every axis says what it measures and in which unit; a y axis whose values span more
than LOG_SPAN (max / smallest positive) is logarithmic.
"""

import numpy as np

from .report_images import WEIGHT_CMAP, shrink

LOG_SPAN = 10.0
LOG_DECADES = 4     # a log axis of the curves shows this many decades below the peak
CHANNELS = (("R", "#d62728"), ("G", "#2ca02c"), ("B", "#1f77b4"))
# What each curve's axis means (the page repeats these under the curves).
AXIS_TEXT = {
    "theta_h": "theta_h, the angle between the half vector and the normal: the highlight's "
               "shape (a narrow peak at 0 is a sharp highlight, a broad one a blurry sheen).",
    "theta_d": "theta_d, the angle between the light and the half vector: the Fresnel rise "
               "toward grazing angles (large theta_d) and retro-reflection (small theta_d, "
               "light and view together).",
    "phi_d": "phi_d, the azimuth of the light about the half vector: how the reflection "
             "changes as light and view turn about the highlight direction (flat for most "
             "isotropic materials; the tree folds it to 0-180 deg by reciprocity).",
}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, dpi=90, tight=True):
    plt = _plt()
    fig.savefig(path, dpi=dpi, bbox_inches="tight" if tight else None)
    plt.close(fig)


def wants_log(values):
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v) & (v > 0)]
    return bool(v.size >= 2 and v.max() / v.min() > LOG_SPAN)


def weight_map(tree, t, path):
    """Weight map T_t with its colour bar (scalar weights), or the RGB weights scaled
    by their maximum (--color-on weights)."""
    plt = _plt()
    w = np.asarray(tree.weights[t], np.float64)
    fig, ax = plt.subplots(figsize=(2.5, 2.1))
    if w.shape[-1] == 1:
        img = np.ma.masked_where(~tree.mask, w[..., 0]) if tree.mask is not None else w[..., 0]
        im = ax.imshow(shrink(img.filled(np.nan)) if np.ma.isMaskedArray(img) else shrink(img),
                       cmap=WEIGHT_CMAP, vmin=0, vmax=max(float(w.max()), 1e-12), interpolation="nearest")
        cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        cb.ax.tick_params(labelsize=7)
        cb.set_label("weight", fontsize=7)
    else:
        ax.imshow(np.clip(shrink(w) / max(float(w.max()), 1e-12), 0, 1), interpolation="nearest")
        ax.set_title(f"RGB weights / {float(w.max()):.3g}", fontsize=7)
    ax.axis("off")
    _save(fig, path)


def _unit(values):
    """'relative (peak 1)' for a curve normalized to a peak of 1, else '1/sr'."""
    return "relative (peak 1)" if abs(float(np.max(values)) - 1.0) < 1e-3 else "f_r factor (1/sr)"


def basis_curves(basis, b, path):
    """One figure per basis: a panel per axis (theta_h, theta_d, phi_d, ...), each with
    every term's leaf on that axis (solid: diffuse term, dashed: specular), per channel,
    and one legend. Returns the axes drawn, or [] when the basis has no 1D curve."""
    from .evaluate import hsv_to_rgb
    plt = _plt()
    from matplotlib.lines import Line2D
    by_axis = {}
    for term in basis.terms:
        for leaf in term.leaves:
            if leaf.is_curve:
                by_axis.setdefault(leaf.axes[0], []).append((term, leaf))
    if not by_axis:
        return []
    known = ("theta_h", "theta_d", "phi_d")
    order = sorted(by_axis, key=lambda a: known.index(a) if a in known else len(known))
    fig, axes = plt.subplots(1, len(order), figsize=(3.0 * len(order) + 1.3, 2.5), squeeze=False,
                             layout="constrained")
    kinds, rgb, gray = set(), False, False
    for ax, name in zip(axes[0], order):
        units, top = set(), 0.0
        for term, leaf in by_axis[name]:
            x = np.degrees(leaf.coords[0])
            y = hsv_to_rgb(leaf.values) if leaf.space == "hsv" else leaf.values
            ls = "--" if term.kind == "specular" else "-"
            kinds.add(term.kind)
            units.add(_unit(y))
            top = max(top, float(np.max(y)))
            if y.shape[-1] == 3:
                rgb = True
                for c, (_, color) in enumerate(CHANNELS):
                    ax.plot(x, y[:, c], color=color, ls=ls, lw=1.2)
            else:
                gray = True
                ax.plot(x, y[:, 0], color="k", ls=ls, lw=1.2)
        if wants_log(np.concatenate([lf.values.ravel() for _, lf in by_axis[name]])):
            ax.set_yscale("log")
            ax.set_ylim(top * 10 ** -LOG_DECADES, top * 2)
        ax.set_xlabel(f"{name} (degrees)", fontsize=8)
        ax.set_ylabel(" / ".join(sorted(units)), fontsize=8)
        ax.set_xlim(0, 180 if name == "phi_d" else 90)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    handles = [Line2D([], [], color="#555", ls="--" if k == "specular" else "-", label=f"{k or 'term'} term")
               for k in sorted(kinds)]
    handles += [Line2D([], [], color=color, lw=2, label=ch) for ch, color in CHANNELS] if rgb else []
    handles += [Line2D([], [], color="k", lw=2, label="scalar (all channels)")] if gray else []
    fig.legend(handles=handles, loc="outside right upper", fontsize=7)
    fig.suptitle(f"basis {b}: each term is the product of its curves; f_r in 1/sr", fontsize=8)
    _save(fig, path, tight=False)            # the constrained layout already fits it
    return order


def levels_plot(tree, path):
    """Cosine-weighted RMS at each level of the tree (as Fig. 19); False without figures."""
    plt = _plt()
    levels = (tree.errors or {}).get("levels") or {}
    if not levels:
        return False
    fig, ax = plt.subplots(figsize=(3.8, 2.6))
    names = list(levels)
    vals = [levels[k]["rms"] for k in names]
    ax.bar(names, vals, color="#4477aa")
    if wants_log(vals):
        ax.set_yscale("log")
    ax.set_xlabel("level of the tree")
    ax.set_ylabel("cosine-weighted RMS (radiance)")
    ax.set_title("error at each level (Fig. 19)", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    _save(fig, path)
    return True


def terms_plot(cmp, path):
    """RMS against K for each method (Figs. 8, 16-17); log y axis when the values span
    more than LOG_SPAN. Returns True when the axis is logarithmic."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    allv = []
    held = cmp.get("heldout") or {}
    for name, marker, label in (("sacls", "o", "SACLS (this tree's method)"), ("pca", "s", "PCA"),
                                ("nmf", "^", "NMF"), ("kmeans", "x", "k-means re-projection")):
        line, = ax.plot(cmp["K"], cmp[name], marker + "-", label=label)
        allv += list(cmp[name])
        if name in held:         # the same colour, dashed, open markers
            ax.plot(cmp["K"], held[name], marker + "--", color=line.get_color(), mfc="none",
                    label=f"{label.split(' (')[0]}, held-out")
            allv += list(held[name])
    if "ward_texel" in cmp:
        ax.axhline(cmp["ward_texel"], color="k", lw=1, ls="--", label="Ward per texel")
        ax.plot(cmp["K"], cmp["ward_kmeans"], "d-", color="#aa3377", label="Ward + k-means")
        allv += [cmp["ward_texel"], *cmp["ward_kmeans"]]
    log = wants_log(allv)
    if log:
        ax.set_yscale("log")
    ax.set_xticks(cmp["K"])
    ax.set_xlabel("number of terms K (clusters for k-means)")
    ax.set_ylabel("RMS of f_r (1/sr)" + (", log scale" if log else ""))
    ax.set_title("RMS against terms (Figs. 8, 16-17): training solid, held-out dashed", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    _save(fig, path)
    return log


def normals_trace(trace, path):
    """Error after each Section 5 alternation (iteration 0: the Ward-fit frames)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(3.8, 2.5))
    ax.plot(range(len(trace)), trace, "o-")
    ax.set_xticks(range(len(trace)))
    ax.set_xlabel("iteration (0 = Ward-fit frames)")
    ax.set_ylabel("gray residual of the\nobservations (RMS)")
    ax.set_title("normal/tangent refinement (Section 5)", fontsize=9)
    ax.grid(alpha=0.3)
    _save(fig, path)
