"""report TREE.ist: a self-contained HTML page about a shade tree (Sections 6, 7).

The page (report_html.py; images in report_images, report_figs, report_relit): the tree
relit under a light the reader moves with a slider; captured shots beside the tree's
relighting of them and error maps (training shots of the tree's own capture, held-out
shots of --heldout); each weight map with its colour scale beside a lit sphere of its
basis BRDF and what it is (report_materials.py); when the tree has its Principled fit
(pbr/), each tabular basis beside its fit on lit spheres, the fitted parameters and the
fit error (report_pbr.py); the 1D curves with axes, units and what each angle means; the capture's plan and coverage; the RMS at each level (as Fig. 19);
the Section 5 normal refinement when tree.errors has it; and, when the capture is at
hand, RMS against the number of terms for SACLS, PCA, NMF and k-means with
re-projection (as Fig. 8) and for the Ward baselines of Figs. 16-17 (report_ward.py: a
Ward fit per texel, Ward fits clustered with k-means), all on the same entries of the
subsampled reflectance matrix of Section 4.4.2 in f_r units, beside each method's error
at cells left out of its fit, and what the SACLS constraints cost and buy (report_terms).
"""
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .atomic import replace_folder
from .errors import ISTError
from .report_figs import basis_curves, levels_plot, normals_trace, terms_plot, weight_map
from .report_html import (clean, curves_html, esc, img, materials_html, page, shots_html,
                          shown_path, sweep_html, table)
from .report_images import ERROR_CMAP, ERROR_SCALE, save_colorbar, save_sphere
from .report_materials import describe, swatch
from .report_pbr import pbr_section
from .report_relit import shots, sweep


def add_arguments(p):
    p.add_argument("tree", help="the .ist folder")
    p.add_argument("-o", "--out", help="report folder (default: TREE.ist/report)")
    p.add_argument("--force", action="store_true", help="replace an existing report at OUT")
    p.add_argument("--capture", help="capture for the terms comparison (default: the tree's own, if present)")
    p.add_argument("--max-terms", type=int, default=5, dest="max_terms",
                   help="largest number of terms K in the comparison")
    p.add_argument("--no-compare", action="store_true", help="leave the tree's capture out: no SACLS/PCA/NMF/k-means comparison, "
                        "training shots or coverage plot (a quick report of the tree alone)")
    p.add_argument("--no-ward", action="store_true", help="skip the Ward baselines (Figs. 16-17) in the comparison")
    p.add_argument("--heldout", metavar="CAPTURE",
                   help="a capture of the same sample that the tree was not decomposed from: "
                        "its shots are shown as held-out predictions")
    p.add_argument("--plan", help="the ist-plan the capture was shot from (default: the one its "
                                  "capture.json names, if still there)")
    p.add_argument("--render", metavar="PNG", help="an image to show at the top (e.g. a Blender render)")
    p.add_argument("--render-sky", metavar="PNG", dest="render_sky",
                   help="a second image beside it: the PBR shading under a sky world "
                        "(tools/render_tree.py --sky-png)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


COMPARE_ROWS = 4096     # texels (matrix rows) every method is fitted and scored on

RMS_CAPTION = ("RMS of f_r (1/sr), confidence-weighted, on the same entries for every curve: "
               "{rows} texels x {cells} {what} x RGB of the subsampled reflectance matrix "
               "(Section 4.4.2). SACLS, PCA, NMF and k-means fit the column-normalized matrix "
               "and are scaled back; only SACLS weights its fit by the confidence. Solid: the "
               "training RMS, on the cells each method was fitted to; dashed: the held-out RMS, "
               "at every 4th cell ({held} cells), left out of every fit and predicted on half "
               "of the texels from bases solved on the other half (a different set of cells, so "
               "compare the methods within each kind, not the two kinds).")
WARD_CAPTION = (" The Ward fits (Ward + Lambert with a free frame per texel, Section 5; one "
                "per texel: a line, as it does not depend on K) use every image of those "
                "texels and are evaluated at the same cells{phi}; Ward + k-means clusters "
                "them into K materials.")


def compare_terms(capture_path, max_terms, seed=0, normals=None, tangents=None, ward=True,
                  progress=None):
    """RMS against K of SACLS, PCA, NMF, k-means re-projection (Fig. 8) and of the Ward
    baselines of Figs. 16-17 (report_ward), all on the same matrix entries; with every
    method's held-out RMS (report_terms: fitted without every 4th cell, scored there)
    and SACLS's objective (Section 4.2.2: the residual plus its two penalties), which is
    what SACLS minimises and falls as terms are added even where the RMS does not.

    With a Tree 3 tree's normals (and tangents) the matrix is built in those per-texel
    frames on the isotropic grid, as decompose does; otherwise as decompose's default.
    """
    from .decompose import Options
    from .factor import kmeans_reproject, nmf, pca
    from .matrix import subsample
    from .report_terms import dominance, fit_rms, heldout_rms, split_columns
    from .report_ward import column_scale, matrix_rms, ward_curves
    cap = _load(capture_path)
    sub, _ = subsample(cap, n_rows=1, seed=seed, mode="grid" if normals is not None else "auto",
                       normals=normals, tangents=tangents)
    rows = np.arange(sub.V.shape[0])
    if len(rows) > COMPARE_ROWS:
        rows = np.sort(np.random.default_rng(seed).choice(len(rows), COMPARE_ROWS, replace=False))
    V, C = sub.V[rows].astype(np.float64), sub.C[rows]
    d = column_scale(V, C)
    Vn = (V / d).astype(np.float32)
    tr, ho = split_columns(len(sub.cells))
    o = Options()
    methods = {"sacls": (lambda X, Cx, K: _sacls_nested(X, Cx, K, o, seed, last), True),
               "pca": (lambda X, Cx, K: pca(X, K), False),
               "nmf": (lambda X, Cx, K: nmf(X, K, seed=seed), True),
               "kmeans": (lambda X, Cx, K: kmeans_reproject(X, K, seed=seed), True)}
    out = {"K": list(range(1, max_terms + 1)), **{m: [] for m in methods},
           "heldout": {m: [] for m in methods}, "dominance": {m: [] for m in methods},
           "sacls_objective": [], "sacls_fit_rms": [],
           "rows": int(len(rows)), "cells": int(len(sub.cells)), "heldout_cells": int(len(ho) // 3),
           "mode": sub.mode, "units": "f_r (1/sr), confidence-weighted RMS"}
    Vt, Ct = np.ascontiguousarray(Vn[:, tr]), np.ascontiguousarray(C[:, tr])
    last: list = []                # SACLS at K - 1, for _sacls_nested
    for K in out["K"]:
        if progress:
            progress(f"SACLS, PCA, NMF, k-means at K={K} of {max_terms}")
        for name, (fit_k, nonneg) in methods.items():
            f = fit_k(Vt, Ct, K)
            out[name].append(matrix_rms((f.W.astype(np.float64) @ f.H) * d[tr], V[:, tr], C[:, tr]))
            out["heldout"][name].append(heldout_rms(f.W, Vn[:, ho], C[:, ho], d[ho], V[:, ho], nonneg))
            out["dominance"][name].append(dominance(f.W))
            if name == "sacls":
                out["sacls_objective"].append(float(f.objective[-1]))
                out["sacls_fit_rms"].append(fit_rms(f, Vt, Ct))
    if ward:
        if progress:
            progress("Ward fits per texel and Ward + k-means")
        out.update(ward_curves(cap, sub, rows, V, C, max_terms, seed, normals, tangents))
    return out


def _sacls_nested(V, C, K, o, seed, last):
    """SACLS at K from its usual start; when its objective ends above the K - 1 fit's
    (last[0]), also from that fit with a K-th term of zero weight (a start whose objective
    is the K - 1 one, which the alternation does not raise), keeping the lower: so the
    objective never rises with K. last[:] becomes this fit."""
    from .factor import sacls
    f = sacls(V, K, o.lam, o.mu, C=C, seed=seed)
    if last and f.objective[-1] > last[0].objective[-1]:
        p = last[0]
        worst = int(np.argmax(np.sum(C * (V - p.W @ p.H) ** 2, axis=1)))
        W0 = np.hstack([p.W, np.zeros((V.shape[0], 1), np.float32)])
        H0 = np.vstack([p.H, np.maximum(V[worst], 0.0)[None]])
        g = sacls(V, K, o.lam, o.mu, C=C, seed=seed, init=(W0, H0))
        f = g if g.objective[-1] < f.objective[-1] else f
    last[:] = [f]
    return f


def terms_caption(cmp):
    grid = cmp["mode"] == "grid"
    text = RMS_CAPTION.format(rows=cmp["rows"], cells=cmp["cells"], held=cmp.get("heldout_cells", "?"),
                              what="grid cells" if grid else "images")
    if "ward_texel" in cmp:
        text += WARD_CAPTION.format(phi=", averaged over 8 phi_h per cell" if grid else "")
    return text


def normals_html(rec, folder):
    """tree.errors['normals'] (Section 5 alternation): iterations and the error trace."""
    trace = [float(v) for v in rec.get("trace", []) if isinstance(v, (int, float))]
    if len(trace) >= 2:
        normals_trace(trace, Path(folder) / "normals.png")
    rows = [(k, json.dumps(rec[k], default=str)) for k in ("iterations", "init", "kept", "refined", "tol", "error")
            if k in rec]
    part = (f"<p>{esc(rec.get('iterations', '?'))} iterations after the "
            f"{esc(rec.get('init', '?'))} initialization; error trace: "
            f"{esc(' -> '.join(f'{v:.5g}' for v in trace))}</p>" + table(("field", "value"), rows))
    return part + (img("normals.png", "normal refinement error trace") if len(trace) >= 2 else "")


def _terms_table(cmp):
    names = [n for n in ("sacls", "pca", "nmf", "kmeans", "ward_kmeans") if n in cmp]
    held = [n for n in ("sacls", "pca", "nmf", "kmeans") if n in cmp.get("heldout", {})]
    extra = [n for n in ("sacls_fit_rms", "sacls_objective") if n in cmp]
    head = (["K", *names] + (["ward_texel"] if "ward_texel" in cmp else [])
            + [f"{n} held-out" for n in held] + extra)
    rows = [[K, *(f"{cmp[n][i]:.5g}" for n in names)]
            + ([f"{cmp['ward_texel']:.5g}"] if "ward_texel" in cmp else [])
            + [f"{cmp['heldout'][n][i]:.5g}" for n in held] + [f"{cmp[n][i]:.5g}" for n in extra]
            for i, K in enumerate(cmp["K"])]
    return table(head, rows)


def _load(capture):
    """A Capture from a path (or a Capture as it is); None stays None."""
    from .capture import load_capture
    from .model import Capture
    return capture if capture is None or isinstance(capture, Capture) else load_capture(capture)


def _capture_name(capture, report_dir):
    return capture.name or shown_path(str(capture.path), report_dir)


def find_plan(capture):
    """The plan an ist-capture was shot from (generator.plan in capture.json, a path
    relative to the manifest), when it is still there and its sha256 matches; else None."""
    from .acquire.plan import load_plan
    if capture is None or capture.layout != "ist-capture":
        return None
    try:
        gen = json.loads(Path(capture.path).read_text()).get("generator") or {}
        rel = gen.get("plan")
        if not isinstance(rel, str) or not rel:
            return None
        p = Path(rel) if Path(rel).is_absolute() else Path(capture.path).parent / rel
        if not p.is_file():
            return None
        plan = load_plan(p)
        want = gen.get("plan_sha256")
        return plan if not want or plan.sha256 == want else None
    except (OSError, ValueError, ISTError):
        return None


def write_report(tree, out, capture=None, max_terms=5, compare=True, ward=True, progress=None,
                 heldout=None, plan=None, render=None, name=None, render_sky=None):
    """Write the report folder atomically (atomic.replace_folder, replacing an old one);
    returns the path of index.html. progress(step, steps, message) hears each stage.

    capture: the tree's own capture (path or Capture): training shots, its coverage plot,
    its plan (when capture.json names it) and the terms comparison (unless compare=False).
    heldout: a capture the tree was not decomposed from (same texel grid): held-out shots.
    plan: an ist-plan path (shown instead of the one the capture names). render: an image
    shown at the top (copied in); render_sky: a second one beside it, the PBR shading
    under a sky. name: the tree's name for the title.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cap, held = _load(capture), _load(heldout)
    steps = 5 + bool(compare and cap is not None) + (tree.pbr is not None)
    done = [0]

    def say(message, same=False):
        done[0] += not same
        if progress:
            progress(done[0], steps, message)

    def build(tmp):
        say("weight maps and the materials they stand for")
        materials = _materials_section(tree, tmp)
        say("relighting: a light sweep and captured shots")
        frames = sweep(tree, tmp)
        sections = [("relight", "Relight it", sweep_html(frames, distant=not tree.size_m))]
        sections += _shots_section(tree, cap, held, tmp, out)
        sections.append(materials)
        if tree.pbr is not None:
            say("the Principled fit: tabular bases beside their fits")
            sections.append(("pbr", "Principled fit (PBR shading)", pbr_section(tree, tmp)))
        say("curves")
        sections += _curves_section(tree, tmp)
        say("errors at each level, normals, plan and coverage")
        parts = _error_parts(tree, tmp)
        sections += _capture_section(cap, plan, tmp)
        if compare and cap is not None:
            say(f"terms comparison, K = 1 to {max_terms}{' with Ward baselines' if ward else ''} "
                "(the longest stage)")
            parts.append(_terms_part(tree, cap, tmp, max_terms, ward,
                                     lambda m: say(f"terms comparison: {m}", True)))
        if parts:
            sections.append(("errors", "Errors", "".join(parts)))
        say("page")
        sections.append(_about_section(tree, out))
        hero = hero_html(tmp, render, render_sky)
        title, subtitle = _titles(tree, cap, out, name)
        (tmp / "index.html").write_text(page(title, subtitle, sections, hero))

    replace_folder(out, build, force=True)
    return out / "index.html"


# Each section of the page: written into the report's folder `tmp`, returned as
# (id, heading, html) or, when it may be absent, as a list of none or one of those.

def _materials_section(tree, tmp):
    """Each term's weight map beside a lit sphere of its basis BRDF, what that basis is
    (report_materials.describe) and its mean weight (inside the mask)."""
    rows = []
    for t, basis in enumerate(tree.bases):
        weight_map(tree, t, tmp / f"weight_{t:02d}.png")
        save_sphere(tmp / f"sphere_{t:02d}.png", basis)
        d = describe(basis)
        d["swatch"] = swatch(d["base"])
        w = tree.weights[t] if tree.mask is None else tree.weights[t][tree.mask]
        rows.append((t, f"weight_{t:02d}.png", f"sphere_{t:02d}.png", d, float(np.mean(w))))
    return ("materials", "Materials: weight maps and basis BRDFs", materials_html(rows))


def _shots_section(tree, cap, held, tmp, out):
    """Captured shots beside the tree's relighting of them and their error maps: the
    training shots of `cap` (when its texel grid is the tree's) and held-out shots of
    `held`, with the error maps' colour scale."""
    parts, res = [], None
    if cap is not None and (cap.height, cap.width) != tuple(tree.shape):
        parts.append(f'<p class="note">No training shots: {esc(_capture_name(cap, out))} has '
                     f"{cap.width}x{cap.height} texels, the tree {tree.shape[1]}x{tree.shape[0]}.</p>")
    elif cap is not None:
        res = shots(tree, cap, tmp, "train")
        parts.append(f"<h3>Training shots</h3>{shots_html(res, True, _capture_name(cap, out))}")
    if held is not None:
        res = shots(tree, held, tmp, "heldout", training=cap)
        parts.append(f"<h3>Held-out shots</h3>{shots_html(res, False, _capture_name(held, out))}")
    if res is not None:
        save_colorbar(tmp / "error_scale.png", ERROR_SCALE, ERROR_CMAP,
                      "|captured - relit| / display white")
        parts.append(img("error_scale.png", "error map colour scale"))
    return [("shots", "Captured and relit", "".join(parts))] if parts else []


def _curves_section(tree, tmp):
    """The 1D curves of each basis BRDF, with axes, units and what each angle means."""
    figs, seen = [], set()
    for b, basis in enumerate(tree.bases):
        axes = basis_curves(basis, b, tmp / f"curves_{b:02d}.png")
        if axes:
            figs.append((b, f"curves_{b:02d}.png"))
            seen.update(axes)
    return [("curves", "Curves of the basis BRDFs", curves_html(figs, seen))] if figs else []


def _error_parts(tree, tmp):
    """The first parts of the Errors section: the RMS at each level (as Fig. 19) and the
    Section 5 normal refinement, each when tree.errors has it."""
    parts = []
    if levels_plot(tree, tmp / "levels.png"):
        parts.append("<h3>Error at each level (Fig. 19)</h3>"
                     + img("levels.png", "error at each level") + table(
            ("level", "RMS", "relative"),
            [(k, f"{v['rms']:.5g}", f"{v['relative']:.4f}") for k, v in tree.errors["levels"].items()]))
    if isinstance((tree.errors or {}).get("normals"), dict):
        parts.append("<h3>Normals and tangents (Section 5)</h3>" + normals_html(tree.errors["normals"], tmp))
    return parts


def _capture_section(cap, plan, tmp):
    """The capture's plan (`plan`, a Plan or a path, else the one cap's capture.json
    names) and the coverage of cap's light and view directions."""
    from .acquire.plan import Plan, load_plan, plot_coverage
    from .inspect_cmd import summarize, write_plot
    cover = []
    the_plan = (plan if isinstance(plan, Plan) else load_plan(plan)) if plan else find_plan(cap)
    if the_plan is not None:
        plot_coverage(the_plan, tmp / "plan.png")
        cover.append("<h3>Capture plan</h3>" + img("plan.png", "capture plan coverage", width=760)
                     + '<p class="note">The plan the capture was shot from: light directions by '
                     "view, and how far each light is from its view's mirror direction (the "
                     "highlight) and from the view (back-scatter).</p>")
    if cap is not None:
        write_plot(summarize(cap, pixels=False), tmp / "coverage.png")
        cover.append("<h3>Capture coverage</h3>" + img("coverage.png", "capture coverage", width=420)
                     + '<p class="note">Every image\'s light and view direction seen from the '
                     "sample's centre (radius: zenith angle).</p>")
    return [("capture", "Capture", "".join(cover))] if cover else []


def _terms_part(tree, cap, tmp, max_terms, ward, progress):
    """RMS against the number of terms for SACLS, PCA, NMF and k-means with re-projection
    (as Fig. 8) and the Ward baselines (Figs. 16-17); terms.json keeps the figures."""
    cmp = compare_terms(cap, max_terms, normals=tree.normals, tangents=tree.tangents,
                        ward=ward, progress=progress)
    from .report_terms import findings
    log = terms_plot(cmp, tmp / "terms.png")
    (tmp / "terms.json").write_text(json.dumps(cmp, indent=1))
    said = findings(cmp, tree.n_terms)
    return ("<h3>SACLS against PCA, NMF, k-means, a Ward fit per texel and "
            "Ward + k-means (Figs. 8, 16-17)</h3>"
            + img("terms.png", "RMS against the number of terms")
            + f'<p class="note">{esc(terms_caption(cmp))}'
            + (" The RMS axis is logarithmic: the values span decades." if log else "")
            + "</p>" + (f"<p>{esc(' '.join(said))}</p>" if said else "") + _terms_table(cmp))


def _about_section(tree, out):
    """The tree's options and provenance, paths shown relative to the report."""
    kv = lambda d: table(("field", "value"), [(k, v if isinstance(v, str) else json.dumps(v, default=str))
                                              for k, v in clean(d, out).items()])
    return ("about", "Options and provenance",
            f"<h3>Options</h3>{kv(tree.options)}<h3>Provenance</h3>{kv(tree.provenance)}"
            '<p class="note">Paths are shown relative to this report (or by name); '
            "tree.json keeps them as they were.</p>")


def _titles(tree, cap, out, name):
    """The page's title and subtitle: terms, level, texels and the capture it came from."""
    title = f"Shade tree {name}" if name else "Shade tree report"
    src = _capture_name(cap, out) if cap is not None else shown_path(
        str(tree.provenance.get("capture", "")), out) or "an unknown capture"
    H, W = tree.shape
    subtitle = (f"{tree.n_terms} materials (terms), {tree.level} level, {W}x{H} texels; "
                f"decomposed from {src}" + (f" ({tree.provenance['n_images']} images)"
                                            if tree.provenance.get("n_images") else ""))
    return title, subtitle


HERO = (("render", "Exact shading, key light", "the exact shade tree under the key light "
                                             "(the IST Key Light sun)"),
        ("render_sky", "PBR shading, sky world", "the Principled fit (pbr/) under a sky "
                                                 "world and the key light, with shadows and bounces"))


def hero_html(folder, render, render_sky):
    """The renders at the top of the page (copied into `folder`): the exact key-light
    render and, beside it, the PBR one under a sky; '' without either."""
    figs = []
    for (stem, caption, alt), src in zip(HERO, (render, render_sky)):
        if not src:
            continue
        dest = stem + Path(src).suffix.lower()
        shutil.copyfile(src, folder / dest)
        figs.append(f"<figure>{img(dest, alt, width=480 if render and render_sky else 640)}"
                    f'<figcaption class="small">{esc(caption)}</figcaption></figure>')
    if not figs:
        return ""
    return ('<section id="render"><h2>Rendered in Blender</h2><div class="grid">'
            + "".join(figs) + "</div></section>")


def _is_report(folder):
    return (Path(folder) / "index.html").is_file()


def _comparison_capture(args, tree):
    """The capture of the terms comparison, or None (with a note) to skip it. Never
    looked at with --no-compare; a provenance path that cannot be looked at is skipped."""
    from .paths import PathProblem, kind
    if args.no_compare:
        return None
    capture = args.capture or tree.provenance.get("capture")
    if not capture:
        return None
    try:
        found = kind(capture) != "missing"
    except PathProblem as exc:
        if args.capture:
            raise ISTError(f"--capture {capture}: {exc}") from None
        print(f"note: capture {capture} {exc}; skipping the terms comparison", file=sys.stderr)
        return None
    if not found:
        print(f"note: capture {capture} not found; skipping the terms comparison")
        return None
    return capture


def _heldout(args, tree):
    """The --heldout capture, loaded and checked (same texel grid, not the tree's own)."""
    from .capture import capture_hash, load_capture
    if not args.heldout:
        return None
    cap = load_capture(args.heldout)
    if (cap.height, cap.width) != tuple(tree.shape):
        raise ISTError(f"--heldout {args.heldout}: its texel grid is {cap.width}x{cap.height} but "
                       f"the tree's is {tree.shape[1]}x{tree.shape[0]}")
    if tree.provenance.get("capture_hash") == capture_hash(cap):
        raise ISTError(f"--heldout {args.heldout}: this is the capture the tree was decomposed "
                       "from, so its shots are not held out")
    return cap


class StageLines:
    """`report: [2/6] lit spheres (1.4 s)` on stderr, one line per stage."""

    def __init__(self, quiet=False, stream=None):
        self.quiet, self.stream = quiet, stream
        self.t0 = time.monotonic()

    def __call__(self, step, total, message):
        if self.quiet:
            return
        stream = self.stream or sys.stderr
        stream.write(f"report: [{step}/{total}] {message} ({time.monotonic() - self.t0:.1f} s)\n")
        stream.flush()


def run(args):
    from .acquire.plan import load_plan
    from .istfile import load_tree
    from .outputs import claim_output
    default = not args.out
    out = Path(args.tree) / "report" if default else Path(args.out)
    tree = load_tree(args.tree)
    capture = _comparison_capture(args, tree)
    heldout = _heldout(args, tree)
    plan = load_plan(args.plan) if args.plan else None
    for flag, f in (("--render", args.render), ("--render-sky", getattr(args, "render_sky", None))):
        if f and not Path(f).is_file():
            raise ISTError(f"{flag} {f}: no such file")
    try:
        claim = claim_output(out, kind="folder", force=getattr(args, "force", False),
                             replaceable=_is_report, what="a report", parents=True, option="-o")
        with claim:
            index = write_report(tree, out, capture, args.max_terms, compare=not args.no_compare,
                                 ward=not getattr(args, "no_ward", False),
                                 progress=StageLines(getattr(args, "quiet", False)),
                                 heldout=heldout, plan=plan, render=args.render,
                                 render_sky=getattr(args, "render_sky", None),
                                 name=Path(args.tree).resolve().name)
    except ISTError as exc:
        if default and "cannot write" in str(exc):
            raise ISTError(f"{exc}; pass -o to write the report elsewhere") from None
        raise
    print(f"wrote {index}")
    return 0
