"""`python -m ist_addon rectify RAW_CAPTURE -o CAPTURE [--texels N] [--camera camera.json]
[--target target.json] [--skip-bad] [--force] [--progress json]`: register the
photographs of a raw capture on the target and resample them onto the sample's texel
grid (photo/rectify.py), writing a rectified ist-capture v1 that `decompose` reads.

Progress as `decompose`'s (a bar on a terminal, or JSON lines with --progress json);
SIGINT and SIGTERM cancel cleanly, and the capture is put in place only at the very end
(atomic), so a cancelled or refused run leaves nothing behind.
"""

import sys
from pathlib import Path

from ..decompose_cmd import Reporter
from ..progress import Progress
from .register import MAX_RMS_PX

STAGES = (("rectify", 1.0),)


class RectifyReporter(Reporter):
    """decompose_cmd.Reporter with the one stage of rectify."""

    def __init__(self, mode, stream=None):
        super().__init__("none", stream)
        self.done()
        stream = sys.stderr if stream is None else stream
        if mode == "auto":
            mode = "bar" if stream.isatty() else "none"
        self.mode = mode
        self.progress = Progress(None if mode == "none" else self).plan(STAGES)
        if mode != "none":
            self.progress.start_heartbeat(0.2)


def add_arguments(p):
    p.add_argument("raw", metavar="RAW_CAPTURE", help="raw capture folder or its capture.json "
                                                      "(\"rectified\": false)")
    p.add_argument("-o", "--out", required=True, help="rectified capture folder to write")
    p.add_argument("--texels", type=int, default=64,
                   help="texels across the target's window (rows follow its aspect)")
    p.add_argument("--camera", type=Path, help="camera file (calibrate-camera); default: the "
                                               "raw capture's \"camera\"")
    p.add_argument("--target", type=Path, help="target file (`target`); default: the raw "
                                               "capture's \"target\"")
    p.add_argument("--max-rms-px", type=float, default=MAX_RMS_PX,
                   help="refuse a photo whose marker reprojection error exceeds this")
    p.add_argument("--skip-bad", action="store_true",
                   help="leave out photos that cannot be registered (listed) instead of stopping")
    p.add_argument("--progress", default="auto", choices=("auto", "bar", "json", "none"),
                   help="progress on stderr: a bar (auto: on a terminal), JSON lines, or none")
    p.add_argument("--force", action="store_true", help="replace an existing capture at OUT")


def _is_capture(folder):
    return (folder / "capture.json").is_file()


def run(args):
    from ..outputs import claim_output
    from .rectify import rectify, summary
    with claim_output(args.out, kind="folder", force=args.force, replaceable=_is_capture,
                      what="a capture", option="-o"):
        rep = RectifyReporter(args.progress)
        res, rc = rep.run(lambda: rectify(
            args.raw, args.out, texels=args.texels, camera_path=args.camera, skip_bad=args.skip_bad,
            force=True, max_rms_px=args.max_rms_px, progress=rep.progress, target_path=args.target))
        if rc:
            return rc
    print(summary(res, args.out))
    for i, m in res.skipped:
        print(f"  left out entry {i}: {m}")
    return 0
