"""decompose CAPTURE -o OUT.ist: factor a capture into a shade tree (Sections 3, 4).

Progress goes to stderr: a bar on a terminal, or JSON lines with --progress json
({"stage", "fraction", "message", "objective"}), which the Blender job runner reads.
SIGINT and SIGTERM cancel cleanly: the tree is written atomically at the very end,
so a cancelled run leaves nothing behind.
"""

import json
import signal
import sys
import time

from .errors import ISTError

# Share of the whole run each stage takes, for one overall fraction.
STAGES = (("normals", 0.0), ("matrix", 0.35), ("terms", 0.2), ("weights", 0.15), ("basis", 0.1),
          ("brdf", 0.15), ("errors", 0.05))


def add_arguments(p):
    p.add_argument("capture", help="capture folder, capture.json, DiLiGenT folder or .lp file")
    p.add_argument("-o", "--out", required=True, help="output .ist folder")
    p.add_argument("--terms", default="auto", help="number of basis materials K, or 'auto' (default)")
    p.add_argument("--levels", default="1d", choices=("tabular", "2d", "1d"),
                   help="deepest level of the tree (default 1d: editable curves)")
    p.add_argument("--color-on", default="brdf", choices=("brdf", "weights"), dest="color_on")
    p.add_argument("--curves", default="rgb", choices=("rgb", "hsv"))
    p.add_argument("--normals", default="auto", choices=("auto", "on", "off"),
                   help="per-texel normal and tangent maps from a Ward fit (Tree 3); auto: when not planar")
    p.add_argument("--normal-iterations", type=int, default=3, dest="normal_iterations",
                   help="Section 5 refinements of the frames against the factorization after the "
                        "Ward fit, until the error stops falling (default 3; 0: Ward frames only)")
    p.add_argument("--tangent-axis", default="wide", choices=("wide", "narrow"), dest="tangent_axis",
                   help="Ward-fit tangent along the wider lobe axis (default) or the narrower one "
                        "(brushed metal: along the brushing)")
    p.add_argument("--grid", default="isotropic", choices=("isotropic", "anisotropic"),
                   help="anisotropic: w_h on a 64x64 parabolic map; the tree then stops at the 2D level")
    p.add_argument("--lam", type=float, default=100.0, help="sparsity weight, units of var(V) (default 100)")
    p.add_argument("--mu", type=float, default=10.0, help="sum-to-one weight, units of var(V) (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-terms", type=int, default=5, dest="max_terms",
                   help="largest K that --terms auto tries (default 5)")
    p.add_argument("--progress", default="auto", choices=("auto", "bar", "json", "none"))
    p.add_argument("--force", action="store_true", help="replace an existing .ist at OUT")


class Reporter:
    """Turns pipeline progress callbacks into a terminal bar or JSON lines on stderr."""

    def __init__(self, mode, stream=sys.stderr):
        if mode == "auto":
            mode = "bar" if stream.isatty() else "none"
        self.mode, self.stream = mode, stream
        self.t0 = time.monotonic()
        self.last = 0.0
        self.peak = 0.0      # the overall fraction never goes back (the Section 5 alternation
                             # re-enters earlier stages)
        self.offsets, acc = {}, 0.0
        for name, share in STAGES:
            self.offsets[name] = (acc, share)
            acc += share

    def overall(self, stage, fraction):
        start, share = self.offsets.get(stage, (0.0, 0.0))
        return min(1.0, start + share * max(0.0, min(1.0, fraction)))

    def __call__(self, stage, fraction, message="", objective=None):
        total = self.peak = max(self.peak, self.overall(stage, fraction))
        if self.mode == "json":
            rec = {"stage": stage, "fraction": round(total, 4), "stage_fraction": round(fraction, 4),
                   "message": message, "objective": objective,
                   "elapsed": round(time.monotonic() - self.t0, 3)}
            self.stream.write(json.dumps(rec) + "\n")
            self.stream.flush()
        elif self.mode == "bar":
            now = time.monotonic()
            if now - self.last < 0.1 and fraction not in (0.0, 1.0):
                return
            self.last = now
            n = int(total * 30)
            self.stream.write(f"\r[{'#' * n}{'.' * (30 - n)}] {total * 100:5.1f}% "
                              f"{now - self.t0:6.1f}s {stage}: {message[:40]:<40}")
            self.stream.flush()

    def done(self):
        if self.mode == "bar":
            self.stream.write("\n")
            self.stream.flush()


def _cancel(signum, frame):
    raise KeyboardInterrupt


def summary(tree, out, seconds):
    lines = [f"wrote {out}: K={tree.n_terms} terms, level {tree.level}, {seconds:.1f} s"]
    for lv, e in (tree.errors.get("levels") or {}).items():
        lines.append(f"  {lv:8s} cosine-weighted RMS {e['rms']:.5g}  relative {e['relative']:.4f}")
    nrm = tree.errors.get("normals")
    if nrm:
        lines.append(f"  normals: Ward init + {nrm['iterations']} refinement iteration(s), kept "
                     f"{nrm['kept']}; error trace " + " -> ".join(f"{e:.5g}" for e in nrm["trace"]))
    scores = tree.errors.get("terms_scores")
    if scores:
        lines.append("  terms auto: held-out RMS " + ", ".join(f"K={k}: {v:.4g}" for k, v in scores.items()))
    return "\n".join(lines)


def run(args):
    from pathlib import Path

    from .capture import capture_hash, load_capture
    from .decompose import Options, decompose
    from .istfile import save_tree

    out = Path(args.out)
    if out.exists() and not args.force:
        raise ISTError(f"{out}: already exists; pass --force to replace it")
    opts = Options(terms=args.terms, levels=args.levels, color_on=args.color_on, curves=args.curves,
                   lam=args.lam, mu=args.mu, seed=args.seed, max_terms=args.max_terms,
                   grid=args.grid, normals=args.normals, normal_iterations=args.normal_iterations,
                   tangent_axis=args.tangent_axis).checked()
    capture = load_capture(args.capture)
    old = {s: signal.signal(s, _cancel) for s in (signal.SIGINT, signal.SIGTERM)}
    rep = Reporter(args.progress)
    t0 = time.monotonic()
    try:
        tree = decompose(capture, opts, progress=rep, capture_hash=capture_hash(capture))
        save_tree(tree, out)
    except KeyboardInterrupt:
        rep.done()
        if args.progress == "json":
            sys.stderr.write(json.dumps({"stage": "cancelled", "fraction": None, "message": "cancelled"}) + "\n")
        print("cancelled: nothing was written", file=sys.stderr)
        return 130
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    rep.done()
    print(summary(tree, out, time.monotonic() - t0))
    return 0
