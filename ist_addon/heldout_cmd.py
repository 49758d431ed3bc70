"""heldout CAPTURE --every N: how well a shade tree predicts directions it never saw.

Holds out every N-th image (indices 0, N, 2N, ...), decomposes the others with the
real pipeline (decompose.decompose, the same options as `decompose`), relights the
tree at the held-out lights and views (relight.relight, Section 7) and prints the
relative RMS against the held-out photographs per image, overall, and on each image's
brightest 2% of pixels (heldout.py: unsaturated pixels inside the mask, in the
photographs' own units). --oracle adds the interpolation oracle of a synthetic capture
(oracle.py: the true masks and naive interpolation of the true BRDF values) beside the
tree; --lambert a per-pixel Lambertian fit to the training images (lambert_fit.py).
--json OUT writes the figures too. Nothing else is written.

Progress goes to stderr as for decompose (a bar on a terminal, JSON lines, or none);
Ctrl-C or SIGTERM cancels; a bad input ends with one `error:` line and status 2.
"""

import time

from .errors import ISTError
from .options import DecomposeOptions

HEARTBEAT = 0.2


def add_arguments(p):
    p.add_argument("capture", help="capture folder, capture.json, DiLiGenT folder or .lp file")
    p.add_argument("--every", type=int, required=True, metavar="N",
                   help="hold out every N-th image (indices 0, N, 2N, ...); train on the others")
    DecomposeOptions.add_arguments(p)          # --terms, --levels, --seed, ... (options.py)
    p.add_argument("--oracle", action="store_true",
                   help="also score the interpolation oracle (synthetic captures with truth/)")
    p.add_argument("--lambert", action="store_true",
                   help="also score a per-pixel Lambertian fit to the training images")
    p.add_argument("--json", metavar="OUT", help="also write the figures to this JSON file")
    p.add_argument("--force", action="store_true", help="replace an existing --json file")
    p.add_argument("--progress", default="auto", choices=("auto", "bar", "json", "none"),
                   help="progress on stderr: a bar (auto: on a terminal), JSON lines, or none")


def stages(oracle, lambert):
    """The command's stages and their rough weights (seconds on a small capture)."""
    out = [("decompose", 20.0)]
    out += [("oracle", 1.0)] if oracle else []
    out += [("lambert", 1.0)] if lambert else []
    return out + [("relight", 2.0)]


def run(args):
    from .decompose_cmd import Reporter
    from .heldout import score, split
    from .outputs import check_output

    opts = DecomposeOptions.from_args(args).validate()
    if args.json:
        check_output(args.json, kind="file", force=args.force, option="--json")
    from .capture import load_capture
    capture = load_capture(args.capture)
    train, held = split(capture, args.every)
    t0 = time.monotonic()
    rep = Reporter(args.progress, stages=stages(args.oracle, args.lambert))

    def work():
        models, tree, notes = _models(args, opts, capture, train, held, rep.progress)
        rep.progress("relight", 0.0, f"relighting {len(held)} held-out images")
        figures = score(capture, held, models,
                        progress=lambda d, t: rep.progress("relight", d / t, f"image {d}/{t}"))
        return tree, notes, figures

    result, rc = rep.run(work, "cancelled")
    if rc:
        return rc
    tree, notes, figures = result
    doc = {"capture": str(capture.path), "every": args.every, "n_images": capture.n_images,
           "n_train": train.n_images, "n_heldout": len(held), "terms": tree.n_terms,
           "level": tree.level, "seconds": round(time.monotonic() - t0, 2), **notes,
           "models": figures}
    if args.json:
        from .atomic import write_json
        write_json(args.json, doc)
    print(table(doc))
    return 0


def _models(args, opts, capture, train, held, progress):
    """({name: predict(entry)}, tree, notes) of the tree (decomposed here), the oracle and
    the Lambert fit; notes: {'oracle_source': 'analytic' | 'unmixed'} with the oracle."""
    from .decompose import decompose
    from .geometry import texel_positions
    from .relight import relight
    if not train.entries:
        raise ISTError(f"{capture.path}: no training image left")
    notes = {}
    if args.oracle:        # checked before the long decomposition
        from .oracle import InterpolationOracle, load_truth
        load_truth(capture)
    tree = decompose(train, opts, progress=progress.sub("decompose"))
    pos = texel_positions(capture).reshape(-1, 3)

    def tree_predict(e):
        return relight(tree, e.light, e.view, e.intensity, positions=pos)

    models = {"tree": tree_predict}
    if args.oracle:
        progress("oracle", 0.0, "interpolation oracle")
        oracle = InterpolationOracle(capture, train.entries,
                                     progress=lambda d, t: progress("oracle", d / t, f"image {d}/{t}"))
        models["oracle"] = oracle.predict
        notes["oracle_source"] = oracle.source
        progress("oracle", 1.0, f"oracle: {oracle.source} BRDF values")
    if args.lambert:
        from .lambert_fit import LambertFit
        progress("lambert", 0.0, "per-pixel Lambertian fit")
        fit = LambertFit(capture, train.entries,
                         progress=lambda d, t: progress("lambert", d / t, f"image {d}/{t}"))
        models["lambert"] = fit.predict
    return models, tree, notes


def _fmt(x):
    return f"{x:8.4f}" if x == x else "     nan"


def table(doc):
    """The figures as text: one row per held-out image, then overall, median and worst."""
    models = doc["models"]
    names = list(models)
    head = f"{'image':28s}" + "".join(f" {n + ' rel':>10s} {'top 2%':>8s} {'share':>6s}" for n in names)
    N = doc["every"]
    lines = [f"held out {doc['n_heldout']} of {doc['n_images']} images (entries 0, {N}, {2 * N}, ...), "
             f"trained on {doc['n_train']}: K={doc['terms']}, level {doc['level']}, "
             f"{doc['seconds']:.1f} s",
             "relative RMS on the unsaturated pixels inside the mask; top 2%: on each image's "
             "brightest 2%; share: of the squared error there", head]
    for i in range(len(models[names[0]]["images"])):
        im0 = models[names[0]]["images"][i]
        label = f"{im0['index']:4d} {im0['name']}"[:28]
        row = f"{label:28s}"
        for n in names:
            im = models[n]["images"][i]
            row += f"   {_fmt(im['relative'])} {_fmt(im['bright_relative'])} {im['bright_share']:6.0%}"
        lines.append(row)
    for key, label in (("relative", "overall"), ("median_image", "median image"), ("worst_image", "worst image")):
        row = f"{label:28s}"
        for n in names:
            m = models[n]
            row += f"   {_fmt(m[key])}"
            row += f" {_fmt(m['bright_relative'])} {m['bright_share']:6.0%}" if key == "relative" else " " * 16
        lines.append(row.rstrip())
    return "\n".join(lines)
