"""The camera file (format "ist-camera", written by calibrate-camera, read by
calibrate-lights --camera and by rectify).

    {"format": "ist-camera", "version": 1, "model": "opencv",
     "image_size": [width, height],          pixels of the calibrated photos
     "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
     "distortion": [k1, k2, p1, p2, k3],     OpenCV's radial-tangential model
     "rms_px": 0.21, "board": "board.json", "photos": [{"image", "corners", "rms_px"}]}

Conventions are OpenCV's: pixel (0, 0) is the centre of the top-left pixel, u right,
v down; the camera frame is x right, y down, z forward (into the scene). `to_view_frame`
turns it into the frame of lights.json and of docs/capture-format.md's view
directions: x right, y up, z toward the camera.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import ISTError, path_name, quote
from .target import read_json

FORMAT = "ist-camera"
VERSION = 1
TO_VIEW_FRAME = np.diag([1.0, -1.0, -1.0])     # OpenCV camera frame -> x right, y up, z back


@dataclass(frozen=True)
class Camera:
    K: np.ndarray             # (3, 3)
    dist: np.ndarray          # (5,) k1 k2 p1 p2 k3
    size: tuple               # (width, height)

    def rays(self, uv):
        """Unit rays (N, 3), OpenCV camera frame, through distorted pixels uv (N, 2)."""
        from .aruco import cv2
        pts = np.asarray(uv, np.float64).reshape(-1, 1, 2)
        n = cv2().undistortPointsIter(pts, self.K, self.dist, None, None,
                                      (3, 50, 1e-12)).reshape(-1, 2)
        r = np.concatenate([n, np.ones((len(n), 1))], 1)
        return r / np.linalg.norm(r, axis=1, keepdims=True)

    def meta(self):
        return {"format": FORMAT, "version": VERSION, "model": "opencv",
                "image_size": list(self.size), "K": self.K.tolist(),
                "distortion": self.dist.tolist()}


def load_camera(path):
    """Camera of an ist-camera JSON file; one ISTError naming the file and the field."""
    obj = read_json(path, FORMAT)
    where = path_name(path)
    try:
        K = np.asarray(obj["K"], dtype=float)
        dist = np.asarray(obj["distortion"], dtype=float).ravel()
        size = tuple(int(v) for v in obj["image_size"])
    except KeyError as exc:
        raise ISTError(f"{where}: missing field {quote(exc.args[0])}") from None
    except (TypeError, ValueError):
        raise ISTError(f"{where}: K, distortion and image_size must be numbers") from None
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ISTError(f"{where}: K: a 3 x 3 matrix with positive fx, fy expected")
    if dist.size not in (4, 5, 8, 12, 14) or not np.isfinite(dist).all():
        raise ISTError(f"{where}: distortion: 4, 5, 8, 12 or 14 OpenCV coefficients expected")
    if len(size) != 2 or min(size) < 1:
        raise ISTError(f"{where}: image_size: [width, height] expected")
    return Camera(K, dist, size)
