"""Camera intrinsics and lens distortion from photos of a ChArUco board (issue 14, item 3).

For each photo cv2.aruco.CharucoDetector finds the board's markers and interpolates its
chessboard corners (sub-pixel); board.matchImagePoints pairs them with the board's
object points (mm), and cv2.calibrateCameraExtended fits K and the five coefficients
k1 k2 p1 p2 k3 to all photos at once (Zhang's method, then Levenberg-Marquardt). The
RMS reprojection error in pixels is over every corner of every used photo.

A photo with fewer than MIN_CORNERS corners is not used; fewer than MIN_PHOTOS usable
photos is one ISTError naming the photos and how many corners each had.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ISTError, path_name, warn
from . import aruco
from .camera import Camera
from .photos import gray8

MIN_CORNERS = 8       # per photo: enough for a homography and then some
MIN_PHOTOS = 3        # Zhang's method needs >= 3 views of a plane for a full K


@dataclass
class Detection:
    path: Path
    size: tuple               # (width, height)
    obj: np.ndarray           # (N, 3) board points, mm
    img: np.ndarray           # (N, 2) pixels

    @property
    def count(self):
        return len(self.img)


def detect(path, spec, board=None, detector=None):
    """The ChArUco corners of one photo (a Detection; count may be 0)."""
    cv2 = aruco.cv2()
    board = board if board is not None else spec.board()
    detector = detector if detector is not None else cv2.aruco.CharucoDetector(board)
    gray = gray8(path)
    corners, ids, _, _ = detector.detectBoard(gray)
    size = (gray.shape[1], gray.shape[0])
    if ids is None or len(ids) == 0:
        return Detection(Path(path), size, np.zeros((0, 3)), np.zeros((0, 2)))
    obj, img = board.matchImagePoints(corners, ids)
    return Detection(Path(path), size, np.asarray(obj, np.float64).reshape(-1, 3),
                     np.asarray(img, np.float64).reshape(-1, 2))


@dataclass
class Calibration:
    camera: Camera
    rms_px: float
    used: list                # Detections that went into the fit
    per_photo_rms: list       # px, one per used photo
    skipped: list             # Detections with too few corners
    rvecs: list
    tvecs: list


def calibrate(paths, spec, fix_k3=False, zero_tangent=False):
    """Calibrate from the photos `paths` of the board `spec` (target.BoardSpec)."""
    cv2 = aruco.cv2()
    if not paths:
        raise ISTError("calibrate-camera: no photos given")
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    dets = [detect(p, spec, board, detector) for p in paths]
    size = dets[0].size
    for d in dets[1:]:
        if d.size != size:
            raise ISTError(f"{path_name(d.path)}: photo is {d.size[0]}x{d.size[1]}, but "
                           f"{path_name(dets[0].path)} is {size[0]}x{size[1]}; one camera "
                           "setting (resolution, orientation) per calibration")
    used = [d for d in dets if d.count >= MIN_CORNERS]
    skipped = [d for d in dets if d.count < MIN_CORNERS]
    if len(used) < MIN_PHOTOS:
        few = ", ".join(f"{path_name(d.path)} ({d.count})" for d in skipped[:12])
        more = f" and {len(skipped) - 12} more" if len(skipped) > 12 else ""
        raise ISTError(f"too few ChArUco corners: {len(used)} of {len(dets)} photos have at "
                       f"least {MIN_CORNERS} corners of the {spec.squares[0]}x{spec.squares[1]} "
                       f"board ({spec.dictionary}), {MIN_PHOTOS} are needed; corners found in "
                       f"{few}{more}. Check the board file, the dictionary and the focus")
    if skipped:
        warn(f"{len(skipped)} photo(s) with fewer than {MIN_CORNERS} corners not used: "
             + ", ".join(f"{path_name(d.path)} ({d.count})" for d in skipped[:12]))
    flags = (cv2.CALIB_FIX_K3 if fix_k3 else 0) | (cv2.CALIB_ZERO_TANGENT_DIST if zero_tangent else 0)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    obj = [d.obj.astype(np.float32) for d in used]
    img = [d.img.astype(np.float32) for d in used]
    try:
        rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
            obj, img, size, None, None, flags=flags, criteria=crit)
    except cv2.error as exc:
        raise ISTError(f"calibration failed on {len(used)} photos ({str(exc).strip().splitlines()[-1]}); "
                       "take photos at more varied angles") from None
    camera = Camera(np.asarray(K, float), np.asarray(dist, float).ravel()[:5], size)
    return Calibration(camera, float(rms), used, [float(e) for e in np.ravel(per_view)],
                       skipped, list(rvecs), list(tvecs))
