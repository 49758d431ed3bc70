"""Draw a printable target: `python -m ist_addon target --out target.pdf|png
--sample-mm W H [--dpi 600]`, or a ChArUco calibration board with `--charuco`.

The description is written beside the drawing with the same name and .json (target.json
for target.pdf), or to --json. Frame target (format ist-target): every marker's corners
in mm in the sample frame, origin at the window's centre, x right, y up (see target.py).
ChArUco board (format ist-charuco): squares, square and marker size, dictionary, for
`calibrate-camera --board`.
"""

from pathlib import Path

from ..atomic import write_json
from ..errors import ISTError, path_name
from ..outputs import check_output
from . import aruco, drawing, target


def add_arguments(p):
    p.add_argument("-o", "--out", type=Path, required=True,
                   help="drawing to write: .pdf (vector) or .png (at --dpi)")
    p.add_argument("--sample-mm", type=float, nargs=2, metavar=("W", "H"),
                   help="size of the sample's window (frame target; required without --charuco)")
    p.add_argument("--charuco", action="store_true",
                   help="draw a ChArUco board for calibrate-camera instead of a frame target")
    p.add_argument("--dpi", type=float, default=600.0, help="resolution of a PNG")
    p.add_argument("--dictionary", default=aruco.DEFAULT_DICTIONARY,
                   help="OpenCV ArUco dictionary name")
    p.add_argument("--marker-mm", type=float,
                   help="marker side (default: 15 for the frame, 22 for the ChArUco board)")
    p.add_argument("--gap-mm", type=float, default=5.0,
                   help="frame target: white gap between the window and the markers")
    p.add_argument("--spacing-mm", type=float, default=5.0,
                   help="frame target: least space between neighbouring markers")
    p.add_argument("--squares", type=int, nargs=2, default=[7, 5], metavar=("X", "Y"),
                   help="ChArUco board: squares across and down")
    p.add_argument("--square-mm", type=float, default=30.0, help="ChArUco board: square side")
    p.add_argument("--json", type=Path,
                   help="description to write (default: --out with the suffix .json)")
    p.add_argument("--force", action="store_true", help="replace existing files")


def run(args):
    kind = args.out.suffix.lower()
    if kind not in (".pdf", ".png"):
        raise ISTError(f"--out {path_name(args.out)}: must end in .pdf or .png")
    js = args.json or args.out.with_suffix(".json")
    if js.resolve() == args.out.resolve():
        raise ISTError(f"--json {path_name(js)}: must differ from --out")
    if kind == ".png" and not (50 <= args.dpi <= 4800):
        raise ISTError(f"--dpi: between 50 and 4800, got {args.dpi:g}")
    if args.charuco:
        spec = target.board_spec(tuple(args.squares), args.square_mm,
                                 22.0 if args.marker_mm is None else args.marker_mm,
                                 args.dictionary)
        lay = target.charuco_layout(spec)
    else:
        if args.sample_mm is None:
            raise ISTError("--sample-mm W H is required for a frame target (or pass --charuco)")
        lay = target.frame_target(args.sample_mm,
                                  15.0 if args.marker_mm is None else args.marker_mm,
                                  args.gap_mm, args.spacing_mm, args.dictionary)
    check_output(args.out, kind="file", force=args.force)
    check_output(js, kind="file", force=args.force, option="--json")
    if kind == ".pdf":
        drawing.write_pdf(args.out, lay)
        how = "vector PDF"
    else:
        rows, cols = drawing.write_png(args.out, lay, args.dpi)
        how = f"{cols}x{rows} PNG at {args.dpi:g} dpi"
    write_json(js, lay.meta)
    pw, ph = lay.page_mm
    what = (f"ChArUco board {spec.squares[0]}x{spec.squares[1]}" if args.charuco
            else f"frame of {len(lay.meta['markers'])} markers around "
                 f"{lay.meta['sample_mm'][0]:g} x {lay.meta['sample_mm'][1]:g} mm")
    print(f"{args.out}: {what}, {args.dictionary}, page {pw:.1f} x {ph:.1f} mm, {how}; "
          f"print at 100%")
    print(f"{js}: description ({lay.meta['format']})")
    return 0
