"""Normals benchmark (Tree 3 issue): a 256 x 256, 400-image capture through decompose --normals on.

Generates once (cached under build/bench_cache/, ignored by git) a synthetic embossed
capture (ist_addon.synth preset 'demo' at 256 x 256, 400 images, normals=True), then
runs in this process, REPEATS times each:

* decompose --normals on (Ward init + the Section 5 alternation), timing the normals
  stage (Ward fit + refinements, from its progress callbacks) and the whole run;
* decompose --normals off, the baseline in the same run.

Also times a per-texel scipy.optimize.least_squares fit of the same Ward + Lambert
model (one start: the Lambertian normal; the batched fit tries several, so the ratio
flatters scipy) on BASELINE_TEXELS random texels, extrapolated to every texel, for
the ratio against the batched fit.  Prints medians and ratios; the last line is
`bench-normals: seconds=<s> normals=<s> ward=<s> ratio_off=<x>`.
"""

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_cache import CACHE, cached_synth  # noqa: E402

SIZE, N_IMAGES, SEED = 256, 400, 0
REPEATS = int(os.environ.get("IST_BENCH_REPEATS", "1"))
ITERATIONS = int(os.environ.get("IST_BENCH_NORMAL_ITERATIONS", "3"))
BASELINE_TEXELS = int(os.environ.get("IST_BENCH_BASELINE_TEXELS", "64"))
CAPTURE = CACHE / f"normals-{SIZE}-{N_IMAGES}-s{SEED}"


def ensure_capture():
    cached_synth(CAPTURE, preset="demo", size=(SIZE, SIZE), n_images=N_IMAGES, normals=True,
                 seed=SEED)


class StageClock:
    """Seconds spent in each progress stage, and inside the Ward fit."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.stage, self.since, self.seconds = None, self.t0, {}
        self.ward_end = None

    def __call__(self, stage, fraction, message="", objective=None):
        now = time.perf_counter()
        if stage != self.stage:
            if self.stage is not None:
                self.seconds[self.stage] = self.seconds.get(self.stage, 0.0) + now - self.since
            self.stage, self.since = stage, now
        if stage == "normals" and message.startswith("frames for"):
            self.ward_end = now - self.t0

    def finish(self):
        self("done", 1.0)
        return time.perf_counter() - self.t0


def run(cap, normals):
    from ist_addon.decompose import Options, decompose
    clock = StageClock()
    tree = decompose(cap, Options(normals=normals, normal_iterations=ITERATIONS), progress=clock)
    return clock.finish(), clock, tree


def scipy_baseline(cap):
    """Seconds per texel of a per-texel scipy least_squares Ward fit on a random subset."""
    from scipy.optimize import least_squares

    from ist_addon.normals import gather_samples, lambertian_normals
    from ist_addon.normals import ward as WD
    rng = np.random.default_rng(SEED)
    idx = np.sort(rng.choice(cap.height * cap.width, BASELINE_TEXELS, replace=False))
    smp = gather_samples(cap, texels=idx)
    Y, w = smp.gray()
    n_l, rho_l, _ = lambertian_normals(smp)
    wi, wo = smp.directions(slice(None))
    h = WD.half_vectors(wi, wo)
    t = time.perf_counter()
    for p in range(smp.n_texels):
        B0 = WD.frames_from(n_l[p:p + 1])
        sw = np.sqrt(w[p])

        def model(x):
            B = WD.rotate_frames(B0, x[None, :3])
            I, J = WD.ward_radiance(WD.local(B, wi), WD.local(B, wo), WD.local(B, h), x[None, 3:],
                                    jacobian=True)
            return I[0], J[0]

        x0 = np.r_[0.0, 0.0, 0.0, np.log(max(rho_l[p].mean(), 1e-3) / np.pi), np.log(0.1),
                   np.log(0.3), np.log(0.12)]
        least_squares(lambda x: sw * (model(x)[0] - Y[p]), x0,
                      jac=lambda x: sw[:, None] * model(x)[1], method="lm", max_nfev=200)
    return (time.perf_counter() - t) / smp.n_texels


def main():
    ensure_capture()
    from ist_addon.capture import load_capture
    cap = load_capture(CAPTURE)
    on, off, norm, ward = [], [], [], []
    for r in range(REPEATS):
        s_on, clock, tree = run(cap, "on")
        s_off, _, _ = run(cap, "off")
        on.append(s_on)
        off.append(s_off)
        norm.append(clock.seconds.get("normals", 0.0))
        ward.append(clock.ward_end or 0.0)
        rec = tree.errors["normals"]
        print(f"  run {r + 1}/{REPEATS}: --normals on {s_on:.1f} s (Ward fit {ward[-1]:.1f} s, normals "
              f"stage {norm[-1]:.1f} s; " + ", ".join(f"{k} {v:.1f}" for k, v in clock.seconds.items())
              + f"), --normals off {s_off:.1f} s")
        print(f"    alternation: {rec['iterations']} iteration(s), kept {rec['kept']}, trace "
              + " -> ".join(f"{e:.5g}" for e in rec["trace"]))
    med = {k: statistics.median(v) for k, v in (("on", on), ("off", off), ("normals", norm), ("ward", ward))}
    per_texel = scipy_baseline(cap)
    n_tex = int(cap.mask.sum())
    scipy_all = per_texel * n_tex
    print(f"decompose {SIZE}x{SIZE}, {N_IMAGES} images, {ITERATIONS} normal iteration(s): median of "
          f"{REPEATS} run(s): --normals on {med['on']:.1f} s (Ward fit {med['ward']:.1f} s, normals "
          f"stage {med['normals']:.1f} s), --normals off {med['off']:.1f} s, ratio {med['on'] / med['off']:.2f}")
    print(f"per-texel scipy least_squares Ward fit: {per_texel * 1e3:.1f} ms a texel on {BASELINE_TEXELS} "
          f"texels, {scipy_all:.0f} s extrapolated to {n_tex}: {scipy_all / max(med['ward'], 1e-9):.1f}x the "
          f"batched fit; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"bench-normals: seconds={med['on']:.1f} normals={med['normals']:.1f} ward={med['ward']:.1f} "
          f"ratio_off={med['on'] / med['off']:.2f}")


if __name__ == "__main__":
    main()
