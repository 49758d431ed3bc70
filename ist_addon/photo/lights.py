"""Light directions from photos of a mirror sphere (issue 14, item 6), as RTI tools do.

1. The sphere's outline: the mask's 0.5 crossings between 4-neighbouring pixels
   (linearly interpolated, so an anti-aliased mask gives sub-pixel edge points), fitted
   by a circle in the least-squares sense (algebraic fit, then Gauss-Newton on the
   geometric distances).
2. Each photo's highlight: inside the circle (less an edge band), the brightest blob.
   Saturated photos (pixels at the maximum code value, in any channel): the centroid of
   the saturated connected component holding the most saturated pixels. Otherwise the
   intensity-weighted centroid of the connected region above half the peak around the
   peak pixel (the top intensities). Pixel centres are at integer coordinates.
3. The direction: the sphere normal n at the highlight, the view vector v toward the
   camera, and the light l = 2 (n . v) n - v (mirror reflection), in the camera frame
   x right, y up, z toward the camera.
   - orthographic (default): v = (0, 0, 1), n from the pixel's offset from the circle's
     centre over its radius;
   - perspective (a camera file, photo/camera.py): the outline's pixels are undistorted
     into unit rays r_i; the silhouette of a sphere is a cone, r_i . a = cos(alpha),
     fitted linearly (r_i . a' = 1, a = a'/|a'|); with sphere radius 1 the centre is at
     a / sin(alpha); the highlight's ray meets the sphere at p, n = p - centre, v = -ray.
     The light is taken as distant in both cases.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ISTError, path_name
from ..imageio import read_pixels
from .camera import TO_VIEW_FRAME

MIN_RADIUS_PX = 5.0       # a smaller "sphere" is not a sphere
EDGE_BAND = 0.02          # of the radius: the anti-aliased rim is not searched for highlights


# ---------------------------------------------------------------- the sphere

def mask_edge_points(mask):
    """(N, 2) sub-pixel (x = column, y = row) points where the mask crosses 0.5."""
    m = np.asarray(mask, np.float64)
    pts = []
    for axis in (0, 1):
        a = m[:-1, :] if axis == 0 else m[:, :-1]
        b = m[1:, :] if axis == 0 else m[:, 1:]
        cross = (a >= 0.5) != (b >= 0.5)
        r, c = np.nonzero(cross)
        t = (0.5 - a[r, c]) / (b[r, c] - a[r, c])          # 0..1 from a toward b
        if axis == 0:
            pts.append(np.stack([c, r + t], 1))
        else:
            pts.append(np.stack([c + t, r], 1))
    return np.concatenate(pts, 0)


def fit_circle(pts):
    """(cx, cy, r) minimizing the geometric distances of pts (N, 2) to the circle."""
    x, y = pts[:, 0], pts[:, 1]
    A = np.stack([x, y, np.ones_like(x)], 1)                 # x^2 + y^2 = 2a x + 2b y + c
    sol, *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r = np.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
    for _ in range(20):                                      # Gauss-Newton, geometric
        dx, dy = x - cx, y - cy
        d = np.hypot(dx, dy)
        d[d == 0] = 1e-12
        res = d - r
        J = np.stack([-dx / d, -dy / d, -np.ones_like(d)], 1)
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        cx, cy, r = cx + step[0], cy + step[1], r + step[2]
        if np.abs(step).max() < 1e-10:
            break
    return float(cx), float(cy), float(r)


@dataclass(frozen=True)
class Sphere:
    cx: float                 # circle centre, pixels (column, row)
    cy: float
    r: float                  # radius, pixels
    rms_px: float             # of the outline points about the circle
    size: tuple               # (width, height) of the mask
    edge: np.ndarray          # (N, 2) outline points

    def inside(self, shrink=0.0):
        """(rows, cols) bool: pixel centres inside the circle of radius r (1 - shrink)."""
        w, h = self.size
        yy, xx = np.mgrid[0:h, 0:w]
        return (xx - self.cx) ** 2 + (yy - self.cy) ** 2 < (self.r * (1 - shrink)) ** 2


def read_mask(path):
    """The mask as floats in [0, 1] (first channel; any bit depth)."""
    img = read_pixels(path)
    m = img.rgb[..., 0].astype(np.float64)
    if not img.header.is_integer:
        top = float(np.nanmax(m)) if m.size else 0.0
        m = np.nan_to_num(m / top) if top > 0 else np.zeros_like(m)
    return m


def sphere_from_mask(path):
    """Fit the sphere's circle to the largest blob of the mask at `path`."""
    from .aruco import cv2
    m = read_mask(path)
    inside = (m >= 0.5).astype(np.uint8)
    n, labels, stats, _ = cv2().connectedComponentsWithStats(inside, connectivity=4)
    if n < 2:
        raise ISTError(f"{path_name(path)}: the mask has no sphere (no pixel >= half of white)")
    big = 1 + int(np.argmax(stats[1:, cv2().CC_STAT_AREA]))
    area = int(stats[big, cv2().CC_STAT_AREA])
    if area < np.pi * MIN_RADIUS_PX ** 2:
        raise ISTError(f"{path_name(path)}: the mask's largest blob has {area} pixels, too "
                       f"small for a sphere (radius >= {MIN_RADIUS_PX:g} px)")
    # Keep the blob's own rim: values of other blobs and holes do not make crossings.
    keep = labels == big
    filled = cv2().morphologyEx(keep.astype(np.uint8), cv2().MORPH_CLOSE,
                                np.ones((3, 3), np.uint8)).astype(bool)
    near = cv2().dilate(filled.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    pts = mask_edge_points(np.where(near, m, 0.0))
    cx, cy, r = fit_circle(pts)
    rms = float(np.sqrt(np.mean((np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r) ** 2)))
    if not (np.isfinite(r) and r >= MIN_RADIUS_PX) or rms > max(1.0, 0.03 * r):
        raise ISTError(f"{path_name(path)}: the mask's outline is not a circle (fit radius "
                       f"{r:.1f} px, RMS distance {rms:.2f} px)")
    h, w = m.shape
    return Sphere(cx, cy, r, rms, (w, h), pts)


# ---------------------------------------------------------------- highlights

@dataclass(frozen=True)
class Highlight:
    x: float                  # column, pixels
    y: float                  # row, pixels
    saturated: bool
    pixels: int               # pixels in the blob


def find_highlight(path, sphere):
    """The highlight of the photo at `path` on `sphere` (sub-pixel centroid)."""
    from .aruco import cv2
    img = read_pixels(path)
    h, w = img.rgb.shape[:2]
    if (w, h) != tuple(sphere.size):
        raise ISTError(f"{path_name(path)}: image is {w}x{h}, the sphere mask is "
                       f"{sphere.size[0]}x{sphere.size[1]}")
    inside = sphere.inside(EDGE_BAND)
    lum = np.nan_to_num(img.rgb.max(axis=2).astype(np.float64))
    lum[~inside] = 0.0
    peak = float(lum.max())
    if not peak > 0:
        raise ISTError(f"{path_name(path)}: no highlight on the sphere (all black inside the mask)")
    sat = inside & ~img.valid.all(axis=2) if img.header.is_integer else None
    if sat is not None and sat.any():
        _, labels, stats, _ = cv2().connectedComponentsWithStats(sat.astype(np.uint8), connectivity=8)
        k = 1 + int(np.argmax(stats[1:, cv2().CC_STAT_AREA]))
        rr, cc = np.nonzero(labels == k)
        return Highlight(float(cc.mean()), float(rr.mean()), True, len(rr))
    floor = float(np.median(lum[inside]))
    if peak <= 2 * floor + 1e-6:
        raise ISTError(f"{path_name(path)}: no highlight on the sphere (peak {peak:.3g} is not "
                       f"above twice the median {floor:.3g})")
    top = lum >= 0.5 * (peak + floor)
    _, labels = cv2().connectedComponents(top.astype(np.uint8), connectivity=8)
    pr, pc = np.unravel_index(int(np.argmax(lum)), lum.shape)
    rr, cc = np.nonzero(labels == labels[pr, pc])
    wgt = lum[rr, cc] - 0.5 * (peak + floor) + 1e-12
    return Highlight(float((cc * wgt).sum() / wgt.sum()), float((rr * wgt).sum() / wgt.sum()),
                     False, len(rr))


# ---------------------------------------------------------------- directions

def reflect(n, v):
    """Mirror direction of v about the unit normal n (both (..., 3))."""
    return 2 * np.sum(n * v, axis=-1, keepdims=True) * n - v


def direction_orthographic(sphere, hl):
    """Unit light direction (3,), x right, y up, z toward the camera; view (0, 0, 1)."""
    nx = (hl.x - sphere.cx) / sphere.r
    ny = -(hl.y - sphere.cy) / sphere.r
    s = nx * nx + ny * ny
    if s > 1:
        nx, ny, s = nx / np.sqrt(s), ny / np.sqrt(s), 1.0
    n = np.array([nx, ny, np.sqrt(1 - s)])
    l = reflect(n, np.array([0.0, 0.0, 1.0]))
    return l / np.linalg.norm(l)


def silhouette_cone(camera, edge):
    """(axis a (3,), sin alpha) of the sphere's silhouette cone, OpenCV camera frame."""
    rays = camera.rays(edge)
    ap, *_ = np.linalg.lstsq(rays, np.ones(len(rays)), rcond=None)
    cos_a = 1.0 / np.linalg.norm(ap)
    return ap * cos_a, float(np.sqrt(max(1 - cos_a * cos_a, 1e-12)))


def direction_perspective(camera, cone, hl):
    """Unit light direction for a pinhole camera (camera.Camera), in the view frame."""
    a, sin_a = cone
    S = a / sin_a                                   # sphere centre, radius 1
    d = camera.rays([[hl.x, hl.y]])[0]
    b = float(d @ S)
    disc = b * b - (float(S @ S) - 1.0)
    t = b - np.sqrt(max(disc, 0.0))                 # nearer hit (the rim when it grazes)
    n = t * d - S
    n /= np.linalg.norm(n)
    l = reflect(n, -d)
    l = TO_VIEW_FRAME @ (l / np.linalg.norm(l))
    return l


def calibrate_lights(images, mask, camera=None):
    """[(path, direction (3,), Highlight)] for the photos `images` of the sphere in `mask`."""
    sphere = sphere_from_mask(mask)
    if camera is not None and tuple(camera.size) != tuple(sphere.size):
        raise ISTError(f"{path_name(mask)}: mask is {sphere.size[0]}x{sphere.size[1]}, the camera "
                       f"file was calibrated at {camera.size[0]}x{camera.size[1]}")
    cone = silhouette_cone(camera, sphere.edge) if camera is not None else None
    out = []
    for p in images:
        hl = find_highlight(Path(p), sphere)
        l = (direction_perspective(camera, cone, hl) if camera is not None
             else direction_orthographic(sphere, hl))
        out.append((Path(p), l, hl))
    return sphere, out


def angle_deg(a, b):
    """Angles in degrees between unit vectors a and b (..., 3)."""
    c = np.clip(np.sum(np.asarray(a) * np.asarray(b), axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(c))
