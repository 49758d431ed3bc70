"""Printable targets and their JSON descriptions (issue 14, item 2).

Two kinds, both laid out here in millimetres and drawn by drawing.py:

- the **frame target** (format "ist-target"): a ring of ArUco markers around a window
  of W x H mm where the sample goes. Its JSON gives every marker's four corners in the
  **sample frame** of docs/capture-format.md, in mm: origin at the window's centre,
  +x to the right and +y up on the printed page, z = 0 on the paper. Corners are listed
  top-left, top-right, bottom-right, bottom-left as printed, which is the order in which
  cv2.aruco's detector returns a marker's image corners. So `rectify` pairs detected
  image corners with these points one to one (solvePnP) and the texel grid of the
  capture is the window.
- the **ChArUco board** (format "ist-charuco") for camera calibration: OpenCV's
  cv2.aruco.CharucoBoard(squares, square_mm, marker_mm, dictionary). Its JSON holds
  those four numbers and the dictionary name; `board(spec)` rebuilds the very board, and
  its object points are in OpenCV's board frame (origin at the board's top-left corner,
  x right, y down, mm).

A Layout is what gets printed: the page size and the black rectangles on it (page
coordinates in mm, origin at the page's bottom-left corner, y up), plus a label.
"""

import json
import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ISTError, path_name, quote
from . import aruco

TARGET_FORMAT = "ist-target"
BOARD_FORMAT = "ist-charuco"
VERSION = 1

QUIET_MM = 10.0       # white margin around the markers (detectors need a light border)
STRIP_MM = 14.0       # the label and scale bar under the pattern
LINE_MM = 0.3         # width of the window's outline (drawn just outside the window)


@dataclass
class Layout:
    page_mm: tuple                       # (width, height)
    rects: list = field(default_factory=list)   # (x0, y0, x1, y1) black, page mm
    text: list = field(default_factory=list)    # (x, y, string, size in points)
    meta: dict = field(default_factory=dict)    # the JSON description


def _positive(value, option):
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise ISTError(f"{option}: must be a positive number of millimetres, got {quote(value)}")
    return v


def _marker_rects(cells, x0, y0, size):
    """Black cells of one marker (True = black, row 0 on top) whose lower-left corner is at
    page (x0, y0), as rectangles merged along rows."""
    n = cells.shape[0]
    c = size / n
    out = []
    for r in range(n):
        row = cells[r]
        top = y0 + size - r * c
        j = 0
        while j < n:
            if row[j]:
                k = j
                while k < n and row[k]:
                    k += 1
                out.append((x0 + j * c, top - c, x0 + k * c, top))
                j = k
            else:
                j += 1
    return out


def _scale_bar(layout, x0, y0, width_avail):
    """A bar of a round length in the label strip, to check the print's scale."""
    length = 100.0 if width_avail >= 140 else 50.0 if width_avail >= 80 else 20.0
    layout.rects.append((x0, y0, x0 + length, y0 + 1.0))
    layout.text.append((x0 + length + 2.0, y0, f"{length:g} mm", 7))


# ---------------------------------------------------------------- frame target

def _side_positions(lo, hi, s, spacing):
    """Lower edges of markers of size s spread from lo to hi (both ends included)."""
    span = hi - lo
    n = max(2, int(math.floor((span + spacing) / (s + spacing) + 1e-9)))
    pitch = (span - s) / (n - 1)
    return [lo + k * pitch for k in range(n)]


def frame_target(sample_mm, marker_mm=15.0, gap_mm=5.0, spacing_mm=5.0,
                 dictionary=aruco.DEFAULT_DICTIONARY):
    """Layout of the frame target for a W x H mm sample window."""
    W = _positive(sample_mm[0], "--sample-mm W")
    H = _positive(sample_mm[1], "--sample-mm H")
    s = _positive(marker_mm, "--marker-mm")
    g = _positive(gap_mm, "--gap-mm")
    sp = _positive(spacing_mm, "--spacing-mm")
    d = aruco.dictionary(dictionary)
    xs = _side_positions(-W / 2 - g - s, W / 2 + g + s, s, sp)     # top and bottom rows
    ys = _side_positions(-H / 2 - g - s, H / 2 + g + s, s, sp)     # left and right columns
    top, bottom = H / 2 + g, -H / 2 - g - s                        # lower edges of the rows
    left, right = -W / 2 - g - s, W / 2 + g
    # Clockwise from the top-left corner: top row, right column, bottom row, left column.
    lower_left = ([(x, top) for x in xs] + [(right, y) for y in ys[-2:0:-1]]
                  + [(x, bottom) for x in xs[::-1]] + [(left, y) for y in ys[1:-1]])
    size = int(d.bytesList.shape[0])
    if len(lower_left) > size:
        raise ISTError(f"the frame needs {len(lower_left)} markers but {dictionary} has "
                       f"{size}; choose larger --marker-mm or --spacing-mm, or a larger "
                       "dictionary (e.g. DICT_4X4_100)")
    ox = QUIET_MM + s + g + W / 2            # the window centre on the page
    oy = STRIP_MM + QUIET_MM + s + g + H / 2
    lay = Layout(page_mm=(2 * ox, oy + QUIET_MM + s + g + H / 2))
    markers = []
    for mid, (x, y) in enumerate(lower_left):
        lay.rects += _marker_rects(aruco.cells(d, mid), ox + x, oy + y, s)
        corners = [[x, y + s], [x + s, y + s], [x + s, y], [x, y]]
        markers.append({"id": mid, "corners": [[round(a, 6) for a in p] for p in corners]})
    # The window's outline, just outside it, so the sample's area stays white.
    t = LINE_MM
    x0, x1, y0, y1 = ox - W / 2, ox + W / 2, oy - H / 2, oy + H / 2
    lay.rects += [(x0 - t, y1, x1 + t, y1 + t), (x0 - t, y0 - t, x1 + t, y0),
                  (x0 - t, y0, x0, y1), (x1, y0, x1 + t, y1)]
    lay.text.append((QUIET_MM, STRIP_MM - 6.0,
                     f"IST target: window {W:g} x {H:g} mm, {len(markers)} markers of {s:g} mm, "
                     f"{dictionary}. Print at 100% (no scaling).", 7))
    _scale_bar(lay, QUIET_MM, STRIP_MM - 11.0, lay.page_mm[0] - 2 * QUIET_MM)
    lay.meta = {
        "format": TARGET_FORMAT, "version": VERSION, "dictionary": dictionary,
        "units": "mm",
        "frame": "sample frame: origin at the window's centre, x right, y up on the page, "
                 "z out of the paper; corners top-left, top-right, bottom-right, bottom-left",
        "sample_mm": [W, H], "marker_mm": s, "gap_mm": g,
        "page_mm": list(lay.page_mm), "origin_on_page_mm": [ox, oy],
        "window": [[-W / 2, H / 2], [W / 2, H / 2], [W / 2, -H / 2], [-W / 2, -H / 2]],
        "markers": markers,
    }
    return lay


# ---------------------------------------------------------------- ChArUco board

@dataclass(frozen=True)
class BoardSpec:
    dictionary: str
    squares: tuple            # (columns, rows)
    square_mm: float
    marker_mm: float

    def board(self):
        """The cv2.aruco.CharucoBoard (object points in mm, OpenCV's board frame)."""
        cv2 = aruco.cv2()
        return cv2.aruco.CharucoBoard(tuple(int(n) for n in self.squares), float(self.square_mm),
                                      float(self.marker_mm), aruco.dictionary(self.dictionary))

    def meta(self):
        return {"format": BOARD_FORMAT, "version": VERSION, "dictionary": self.dictionary,
                "units": "mm", "squares": list(self.squares), "square_mm": self.square_mm,
                "marker_mm": self.marker_mm,
                "frame": "OpenCV CharucoBoard frame: origin at the board's top-left corner, "
                         "x right, y down"}


def board_spec(squares=(7, 5), square_mm=30.0, marker_mm=22.0,
               dictionary=aruco.DEFAULT_DICTIONARY, where=None):
    """A checked BoardSpec; `where` prefixes messages (a file) instead of option names."""
    opt = (lambda o, k: f"{where}: {k}") if where else (lambda o, k: o)
    try:
        cols, rows = (int(v) for v in squares)
    except (TypeError, ValueError):
        raise ISTError(f"{opt('--squares', 'squares')}: two whole numbers expected, "
                       f"got {quote(squares)}") from None
    if cols < 3 or rows < 3 or (cols, rows) != tuple(squares):
        raise ISTError(f"{opt('--squares', 'squares')}: at least 3 x 3 squares, got {quote(squares)}")
    sq = _positive(square_mm, opt("--square-mm", "square_mm"))
    mk = _positive(marker_mm, opt("--marker-mm", "marker_mm"))
    if mk >= sq:
        raise ISTError(f"{opt('--marker-mm', 'marker_mm')}: the marker ({mk:g} mm) must be "
                       f"smaller than the square ({sq:g} mm)")
    spec = BoardSpec(dictionary, (cols, rows), sq, mk)
    need = (cols * rows) // 2
    aruco.dictionary(dictionary, where=opt("--dictionary", "dictionary"))
    have = aruco.dictionary_size(dictionary)
    if need > have:
        raise ISTError(f"{opt('--squares', 'squares')}: the board needs {need} markers but "
                       f"{dictionary} has {have}; choose a larger dictionary")
    return spec


def charuco_layout(spec):
    """Layout of a ChArUco board: black squares where OpenCV's board has no marker."""
    b = spec.board()
    cols, rows = spec.squares
    sq, s = spec.square_mm, spec.marker_mm
    d = b.getDictionary()
    ox, oy = QUIET_MM, STRIP_MM + QUIET_MM        # page position of the board's bottom-left
    Hb = rows * sq
    lay = Layout(page_mm=(cols * sq + 2 * QUIET_MM, oy + Hb + QUIET_MM))
    white = set()
    for mid, pts in zip(np.asarray(b.getIds()).ravel(), b.getObjPoints()):
        pts = np.asarray(pts, float).reshape(4, 3)
        x0, ytop = float(pts[0, 0]), float(pts[0, 1])            # top-left, board frame
        white.add((int((x0 + s / 2) // sq), int((ytop + s / 2) // sq)))
        lay.rects += _marker_rects(aruco.cells(d, mid), ox + x0, oy + Hb - ytop - s, s)
    for j in range(rows):
        for i in range(cols):
            if (i, j) not in white:
                lay.rects.append((ox + i * sq, oy + Hb - (j + 1) * sq,
                                  ox + (i + 1) * sq, oy + Hb - j * sq))
    lay.text.append((QUIET_MM, STRIP_MM - 6.0,
                     f"IST ChArUco board: {cols} x {rows} squares of {sq:g} mm, markers "
                     f"{s:g} mm, {spec.dictionary}. Print at 100%; measure a square and "
                     "correct square_mm in the JSON if it differs.", 7))
    _scale_bar(lay, QUIET_MM, STRIP_MM - 11.0, lay.page_mm[0] - 2 * QUIET_MM)
    lay.meta = spec.meta()
    return lay


# ---------------------------------------------------------------- reading the JSON files

def read_json(path, fmt):
    try:
        with open(path, encoding="utf-8") as f:
            obj = json.load(f)
    except FileNotFoundError:
        raise ISTError(f"{path_name(path)}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ISTError(f"{path_name(path)}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ISTError(f"{path_name(path)}: not JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(obj, dict) or obj.get("format") != fmt:
        got = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise ISTError(f"{path_name(path)}: not an {fmt} file (format {quote(got)})")
    if obj.get("version") != VERSION or isinstance(obj.get("version"), bool):
        raise ISTError(f"{path_name(path)}: version {quote(obj.get('version'))} is not supported "
                       f"(expected {VERSION})")
    return obj


def load_board(path):
    """BoardSpec of an ist-charuco JSON file; one ISTError naming the file and the field."""
    obj = read_json(path, BOARD_FORMAT)
    where = path_name(path)
    for key in ("dictionary", "squares", "square_mm", "marker_mm"):
        if key not in obj:
            raise ISTError(f"{where}: missing field {quote(key)}")
    sq = obj["squares"]
    if not (isinstance(sq, list) and len(sq) == 2 and all(isinstance(v, int)
                                                           and not isinstance(v, bool) for v in sq)):
        raise ISTError(f"{where}: squares: two whole numbers expected, got {quote(sq)}")
    for key in ("square_mm", "marker_mm"):
        if isinstance(obj[key], bool) or not isinstance(obj[key], (int, float)):
            raise ISTError(f"{where}: {key}: a number expected, got {quote(obj[key])}")
    return board_spec(tuple(sq), obj["square_mm"], obj["marker_mm"], obj["dictionary"], where=where)


@dataclass(frozen=True)
class TargetSpec:
    dictionary: str
    sample_mm: tuple
    markers: dict             # id -> (4, 2) float corners, sample frame mm

    def object_points(self, ids):
        """(len(ids) * 4, 3) sample-frame points (mm, z = 0) of the markers `ids`."""
        pts = np.concatenate([self.markers[int(i)] for i in ids], 0)
        return np.concatenate([pts, np.zeros((len(pts), 1))], 1)


def load_target(path):
    """TargetSpec of an ist-target JSON file; one ISTError naming the file and the entry."""
    obj = read_json(path, TARGET_FORMAT)
    where = path_name(path)
    aruco.dictionary(obj.get("dictionary"), where=f"{where}: dictionary")
    sm = obj.get("sample_mm")
    if not (isinstance(sm, list) and len(sm) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in sm)):
        raise ISTError(f"{where}: sample_mm: two positive numbers expected, got {quote(sm)}")
    ms = obj.get("markers")
    if not isinstance(ms, list) or not ms:
        raise ISTError(f"{where}: markers: a non-empty list expected")
    markers = {}
    for k, m in enumerate(ms):
        try:
            mid = m["id"]
            c = np.asarray(m["corners"], dtype=float)
            ok = (isinstance(mid, int) and not isinstance(mid, bool) and c.shape == (4, 2)
                  and np.isfinite(c).all())
        except (TypeError, KeyError, ValueError):
            ok = False
        if not ok:
            raise ISTError(f"{where}: markers[{k}]: needs an integer id and 4 [x, y] corners")
        if mid in markers:
            raise ISTError(f"{where}: markers[{k}]: id {mid} appears twice")
        markers[mid] = c
    return TargetSpec(obj["dictionary"], tuple(float(v) for v in sm), markers)
