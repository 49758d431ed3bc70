#!/usr/bin/env python
"""Optional real-data check of the capture importer (not part of the test suite's needs).

    .venv/bin/python tools/check_real.py --data ../shared/data

Reads DATA/diligent-ball (DiLiGenT "ball", Shi et al., CVPR 2016) and
DATA/flash-bath-tile/capture.json (MaterialGAN, Guo et al., SIGGRAPH Asia 2020) in place,
prints figures and exits 1 if a check fails. Nothing is written; nothing is copied.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ist_addon.capture import load_capture, read_image  # noqa: E402
from ist_addon.errors import ISTError  # noqa: E402
from ist_addon.geometry import directions, observe, row_blocks  # noqa: E402


class Checks:
    def __init__(self):
        self.failed = []

    def __call__(self, ok, what):
        print(f"  [{'ok' if ok else 'FAIL'}] {what}")
        if not ok:
            self.failed.append(what)


def check_diligent(folder, check):
    print(f"DiLiGenT ball: {folder}")
    t0 = time.perf_counter()
    cap = load_capture(folder)
    check(cap.layout == "diligent", f"layout {cap.layout}")
    check(cap.n_images == 96, f"{cap.n_images} images (expected 96)")
    check((cap.width, cap.height) == (612, 512), f"resolution {cap.width}x{cap.height} (expected 612x512)")
    check(all(e.view.kind == "distant" and list(e.view.vec) == [0, 0, 1] for e in cap.entries),
          "orthographic view (0, 0, 1)")
    check("normals_gt" in cap.extras, f"ground-truth normals: {cap.extras.get('normals_gt')}")
    check(0.01 < cap.mask.mean() < 0.5, f"mask covers {100 * cap.mask.mean():.2f}% of the texels")
    ints = np.array([e.intensity for e in cap.entries])
    print(f"  light intensities: R {ints[:, 0].min():.3f}..{ints[:, 0].max():.3f}, "
          f"G {ints[:, 1].min():.3f}..{ints[:, 1].max():.3f}, B {ints[:, 2].min():.3f}..{ints[:, 2].max():.3f}")
    raw_max = 0
    n_sat = 0
    n_at_max = 0
    fine = 0
    n_in = 0
    f_max = 0.0
    rows = np.flatnonzero(cap.mask.any(axis=1))
    ball_rows = slice(int(rows[0]), int(rows[-1]) + 1)       # observe only where the ball is
    for e in cap.entries:
        rgb, valid = read_image(cap, e)
        raw_max = max(raw_max, int(round(float(rgb.max()) * 65535)))
        n_sat += int(valid.size - np.count_nonzero(valid))
        n_at_max += int(np.count_nonzero(rgb == 1.0))       # code 65535 / 65535
        inside = np.rint(rgb[cap.mask].astype(np.float64) * 65535.0)
        # 8-bit data scaled to 16 bits would only hold multiples of 257.
        fine += int(np.count_nonzero(inside % 257 != 0))
        n_in += inside.size
        ob = observe(cap, e, rgb, valid, rows=ball_rows)
        f_max = max(f_max, float(ob.f_r.max()))
    check(raw_max == 65535, f"maximum raw value {raw_max} (expected 65535: 16-bit range intact)")
    check(fine / n_in > 0.9, f"{100 * fine / n_in:.1f}% of the in-mask codes are not multiples of 257 "
                             "(16-bit precision, not 8-bit upscaled)")
    check(500 <= n_sat <= 3000, f"saturated pixel-channels flagged: {n_sat:,} (expected about 1,400)")
    check(n_sat == n_at_max, f"flags match the codes at 65535 ({n_at_max:,})")
    check(np.isfinite(f_max) and f_max > 0, f"largest f_r sample (cos from +z) {f_max:.4g}")
    print(f"  read in {time.perf_counter() - t0:.1f} s")


def check_flash(manifest, check):
    print(f"flash-bath-tile: {manifest}")
    t0 = time.perf_counter()
    cap = load_capture(manifest)
    check(cap.layout == "ist-capture", f"layout {cap.layout}, color_space {cap.color_space}")
    check(cap.n_images == 9 and (cap.width, cap.height) == (1024, 1024),
          f"{cap.n_images} images of {cap.width}x{cap.height}")
    check(all(e.light.kind == "point" and e.view.kind == "point" for e in cap.entries),
          "point lights and point cameras")
    sx, sy = cap.size_m
    print(f"  size_m {sx:.5f} x {sy:.5f} m")
    corners = np.array([[a * sx / 2, b * sy / 2, 0] for a in (-1, 1) for b in (-1, 1)] + [[0, 0, 0]])
    print("  entry  light (m)                      light dist centre / corners     camera dist centre")
    dists = []
    sep = []
    for e in cap.entries:
        _, rl = directions(e.light, corners)
        _, rv = directions(e.view, corners)
        dists.append(rl)
        sep.append(float(np.linalg.norm(e.light.vec - e.view.vec)))
        print(f"  {e.index:5d}  ({e.light.vec[0]:+.4f}, {e.light.vec[1]:+.4f}, {e.light.vec[2]:.4f})"
              f"   {rl[4]:.4f} / {rl[:4].min():.4f}..{rl[:4].max():.4f}         {rv[4]:.4f}")
    dists = np.array(dists)
    check(0.05 < dists.min() and dists.max() < 0.5,
          f"light distances {dists.min():.4f}..{dists.max():.4f} m")
    check(max(sep) < 1e-3, f"flash co-located with the camera (largest separation {max(sep) * 1000:.2f} mm)")
    th_min, th_max = 90.0, 0.0
    sat = 0
    n = 0
    ang_max = 0.0
    for e in cap.entries:
        rgb, valid = read_image(cap, e)
        sat += int(valid.size - np.count_nonzero(valid))
        n += valid.size
        for rs in row_blocks(cap):
            ob = observe(cap, e, rgb, valid, rows=rs)
            th = np.degrees(np.arccos(np.clip(ob.cos_i.astype(np.float64), -1, 1)))
            th_min, th_max = min(th_min, float(th.min())), max(th_max, float(th.max()))
            ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ob.wi, ob.wo), -1, 1)))
            ang_max = max(ang_max, float(ang.max()))
    check(0.0 <= th_min < th_max < 80.0, f"per-texel theta_i {th_min:.2f}..{th_max:.2f} deg")
    check(ang_max < 1.0, f"angle between wi and wo at most {ang_max:.3f} deg (theta_d close to 0)")
    check(sat < 0.05 * n, f"saturated pixel-channels {sat:,} of {n:,} ({100 * sat / n:.3f}%)")
    print(f"  read in {time.perf_counter() - t0:.1f} s")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--data", required=True, help="folder holding diligent-ball/ and flash-bath-tile/")
    args = ap.parse_args(argv)
    data = Path(args.data)
    if not data.is_dir():
        print(f"error: {data}: no such data folder", file=sys.stderr)
        return 2
    check = Checks()
    for name, fn, target in (("diligent-ball", check_diligent, data / "diligent-ball"),
                             ("flash-bath-tile", check_flash, data / "flash-bath-tile" / "capture.json")):
        try:
            fn(target, check)
        except ISTError as exc:
            check(False, f"{name}: {exc}")
    if check.failed:
        print(f"FAILED: {len(check.failed)} check(s)")
        return 1
    print("all real-data checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
