"""decompose CAPTURE -o OUT.ist: factor a capture into a shade tree (Sections 3, 4).

Progress goes to stderr: a bar on a terminal, or JSON lines with --progress json
({"stage", "fraction", "stage_fraction", "message", "objective", "elapsed", "eta"};
see progress.py), which the Blender job runner reads.
SIGINT and SIGTERM cancel cleanly: the tree is written atomically at the very end,
so a cancelled run leaves nothing behind.
"""

import sys
import time

from .options import DecomposeOptions
from .progress import JsonLines, Progress, bar_line, cancel_on_signals, terminal_width

# The command's stages (decompose.stage_plan splits the first); seconds between heartbeats.
STAGES = (("decompose", 0.98), ("save", 0.02))
HEARTBEAT = 0.2


def add_arguments(p):
    p.add_argument("capture", help="capture folder, capture.json, DiLiGenT folder or .lp file")
    p.add_argument("-o", "--out", required=True, help="output .ist folder")
    DecomposeOptions.add_arguments(p)          # --terms, --levels, ... (options.py)
    p.add_argument("--progress", default="auto", choices=("auto", "bar", "json", "none"),
                   help="progress on stderr: a bar (auto: on a terminal), JSON lines, or none")
    p.add_argument("--force", action="store_true", help="replace an existing .ist at OUT")


class Reporter:
    """Where the run's progress records go: a bar on a terminal, JSON lines
    (progress.JsonLines), or nowhere. self.progress is the run's root: the command's
    stages, decompose then save, with decompose's own stages nested in the first."""

    def __init__(self, mode, stream=None, stages=STAGES):
        stream = sys.stderr if stream is None else stream
        if mode == "auto":
            mode = "bar" if stream.isatty() else "none"
        self.mode, self.stream = mode, stream
        self.json = JsonLines(stream)
        self.last = 0.0
        self.progress = Progress(None if mode == "none" else self).plan(stages)
        if mode != "none":
            self.progress.start_heartbeat(HEARTBEAT)

    def __call__(self, rec):
        if self.mode == "json":
            self.json(rec)
        elif self.mode == "bar":
            now = rec["elapsed"]
            if now - self.last < 0.1 and rec["stage_fraction"] not in (0.0, 1.0):
                return
            self.last = now
            self.stream.write("\r" + bar_line(rec, terminal_width(self.stream)))
            self.stream.flush()

    def done(self):
        """Stop the heartbeat and end the bar's line (once)."""
        if self.progress is None:
            return
        self.progress.stop_heartbeat()
        self.progress = None
        if self.mode == "bar":
            self.stream.write("\n")
            self.stream.flush()

    def cancelled(self):
        """The record operators/job.py takes for a cancel (fraction None)."""
        self.done()
        if self.mode == "json":
            self.json({"stage": "cancelled", "fraction": None, "message": "cancelled"})

    def run(self, work, message="cancelled: nothing was written"):
        """(work(), 0), with SIGINT and SIGTERM as a cancel (progress.cancel_on_signals):
        then (None, 130), after the cancel record and `message` on stderr. The reporter
        is done() either way."""
        with cancel_on_signals():
            try:
                return work(), 0
            except KeyboardInterrupt:
                self.cancelled()
                print(message, file=sys.stderr)
                return None, 130
            finally:
                self.done()


def summary(tree, out, seconds):
    lines = [f"wrote {out}: K={tree.n_terms} terms, level {tree.level}, {seconds:.1f} s"]
    for lv, e in (tree.errors.get("levels") or {}).items():
        lines.append(f"  {lv:8s} cosine-weighted RMS {e['rms']:.5g}  relative {e['relative']:.4f}")
    nrm = tree.errors.get("normals")
    if nrm:
        lines.append(f"  normals: Ward init + {nrm['iterations']} refinement iteration(s), kept "
                     f"{nrm['kept']}; error trace " + " -> ".join(f"{e:.5g}" for e in nrm["trace"]))
    if tree.pbr is not None:
        lines.append("  pbr: Principled fit (pbr/), relative error per basis "
                     + ", ".join(f"{f.rel_rms:.4f}" for f in tree.pbr.bases)
                     + f"; maps {', '.join(tree.pbr.names)}")
    scores = tree.errors.get("terms_scores")
    if scores:
        lines.append("  terms auto: held-out RMS " + ", ".join(f"K={k}: {v:.4g}" for k, v in scores.items()))
    return "\n".join(lines)


def _is_tree(folder):
    return (folder / "tree.json").is_file()


def run(args):
    """OUT is checked (outputs.check_output: writable; --force replaces only a tree),
    recovered after a hard kill (atomic.recover) and locked before any work, so a
    second run to the same OUT stops at once naming this one (13.2, 13.9)."""
    from .outputs import claim_output
    with claim_output(args.out, kind="folder", force=args.force, replaceable=_is_tree,
                      what="a shade tree", option="-o"):
        return _run(args)


def _run(args):
    from pathlib import Path

    from .blocks import runner_for
    from .capture import capture_hash, load_capture
    from .decompose import decompose
    from .istfile import save_tree

    out = Path(args.out)
    opts = DecomposeOptions.from_args(args).validate()
    capture = load_capture(args.capture)
    t0 = time.monotonic()
    with runner_for(opts.scheduler, opts.workers) as runner:     # Dask: before any work
        rep = Reporter(args.progress)

        def work():
            tree = decompose(capture, opts, progress=rep.progress.sub("decompose"),
                             capture_hash=capture_hash(capture), runner=runner)
            rep.progress("save", 0.0, f"writing {out}")
            save_tree(tree, out)
            rep.progress("save", 1.0, f"wrote {out}")
            return tree

        tree, rc = rep.run(work)
        peaks = [] if rc else runner.worker_peaks()
    if rc:
        return rc
    print(summary(tree, out, time.monotonic() - t0))
    if peaks:
        print(f"  {runner.name}: workers={runner.n_workers} rss_per_worker={max(peaks):.0f} MiB "
              f"(peak of the largest; each: {', '.join(f'{p:.0f}' for p in peaks)}) on "
              f"{opts.scheduler}")
    return 0
