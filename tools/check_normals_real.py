#!/usr/bin/env python3
"""Optional real-data check of the Section 5 normal fit on a DiLiGenT object.

    .venv/bin/python tools/check_normals_real.py --data ../shared/data/diligent-ball

Prints the mean angular error (degrees) against Normal_gt.mat inside the mask of
(a) the Lambertian least-squares photometric stereo baseline (all unsaturated samples;
with the darkest / brightest fractions of each pixel dropped; and as the benchmark's
baseline does it: luminance gray, all images, clipped values kept), (b) the published
baseline_lambertian_Normal_l2.mat (Normal_L2) if present, and (c) the per-pixel Ward +
Lambert fit with free frame (ist_addon.normals.fit_ward), with its run time, and with
--decompose (d) the normals of the tree decompose makes (Ward init + Section 5 alternation).

Data: Shi et al., "A Benchmark Dataset and Evaluation for Non-Lambertian and
Uncalibrated Photometric Stereo", CVPR 2016 (research use).  Nothing is copied.
DiLiGenT frame: x right, y up, z toward the orthographic camera, row 0 at the top,
the same as the capture sample frame, so Normal_gt[r, c] is the normal of texel (r, c).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ist_addon.capture import load_capture  # noqa: E402
from ist_addon.errors import ISTError  # noqa: E402
from ist_addon.normals import (Samples, angular_error, fit_ward, gather_samples,  # noqa: E402
                               lambertian_normals)

LUMA = (0.2989, 0.5870, 0.1140)    # rgb2gray weights


def _load_mat(path, name):
    import scipy.io
    m = scipy.io.loadmat(str(path))
    if name not in m:
        raise ISTError(f"{path}: no variable {name!r} (found {sorted(k for k in m if not k.startswith('__'))})")
    return np.asarray(m[name], dtype=np.float64)


def mean_error_deg(n, gt):
    return float(np.degrees(angular_error(n, gt)).mean())


def run_check(data, subsample=0, seed=0, trim=(0.2, 0.1), fit_kwargs=None, log=print):
    """Run the check; return a dict of the figures (degrees, seconds)."""
    data = Path(data)
    cap = load_capture(data)
    gt_file = data / "Normal_gt.mat"
    if not gt_file.is_file():
        raise ISTError(f"{data}: Normal_gt.mat is missing; the check needs ground truth")
    gt = _load_mat(gt_file, "Normal_gt")
    if gt.shape != (cap.height, cap.width, 3):
        raise ISTError(f"{gt_file}: Normal_gt is {gt.shape}, expected "
                       f"({cap.height}, {cap.width}, 3) for these images")
    gt_flat = gt.reshape(-1, 3)
    sel = cap.mask.reshape(-1) & (np.linalg.norm(gt_flat, axis=1) > 0.5)
    idx = np.nonzero(sel)[0]
    if subsample and subsample < idx.size:
        idx = np.sort(np.random.default_rng(seed).choice(idx, subsample, replace=False))
    log(f"{data.name}: {cap.width}x{cap.height}, {cap.n_images} images, "
        f"{int(sel.sum())} pixels in the mask, evaluating {idx.size}")
    t0 = time.perf_counter()
    raw = gather_samples(cap, texels=idx, keep_saturated=True)      # read once
    smp = Samples(wi=raw.wi, wo=raw.wo, I=np.where(raw.conf > 0, raw.I, 0).astype(np.float32),
                  conf=raw.conf, index=raw.index, shape=raw.shape, cos_ref=raw.cos_ref)
    log(f"read images: {time.perf_counter() - t0:.1f} s; "
        f"{int((smp.conf == 0).sum())} of {smp.conf.size} pixel-channels have confidence 0 "
        "(saturated)")
    g = gt_flat[smp.index]
    out = {"pixels": int(smp.n_texels), "images": int(cap.n_images)}

    n_all, _, _ = lambertian_normals(smp)
    out["lambert_all"] = mean_error_deg(n_all, g)
    n_trim, _, _ = lambertian_normals(smp, trim_dark=trim[0], trim_bright=trim[1])
    out["lambert_trimmed"] = mean_error_deg(n_trim, g)
    log(f"(a) Lambertian least squares, all unsaturated samples: {out['lambert_all']:.2f} deg")
    log(f"(a) Lambertian least squares, darkest {trim[0]:.0%} and brightest {trim[1]:.0%} "
        f"per pixel dropped: {out['lambert_trimmed']:.2f} deg")

    # the benchmark's own baseline: luminance gray, every image, clipped values kept
    lum = raw.I @ np.array(LUMA, dtype=np.float32)
    bench = Samples(wi=raw.wi, wo=raw.wo, I=np.repeat(lum[..., None], 3, axis=2),
                    conf=np.ones_like(raw.conf), index=raw.index, shape=raw.shape)
    n_bench, _, _ = lambertian_normals(bench)
    out["lambert_benchmark_style"] = mean_error_deg(n_bench, g)
    log(f"(a) Lambertian least squares as the benchmark baseline does it (luminance, all "
        f"images, saturated values kept): {out['lambert_benchmark_style']:.2f} deg")
    del raw, bench

    l2_file = data / "baseline_lambertian_Normal_l2.mat"
    if l2_file.is_file():
        l2 = _load_mat(l2_file, "Normal_L2").reshape(-1, 3)[smp.index]
        out["published_l2"] = mean_error_deg(l2, g)
        log(f"(b) published Normal_L2 vs Normal_gt: {out['published_l2']:.2f} deg "
            "(DiLiGenT publishes 4.10 for ball)")
        out["lambert_benchmark_style_vs_l2"] = mean_error_deg(n_bench, l2)
        log(f"    our benchmark-style Lambertian normals vs Normal_L2: "
            f"{out['lambert_benchmark_style_vs_l2']:.2f} deg apart")
    else:
        log("(b) baseline_lambertian_Normal_l2.mat not present: skipped")

    t0, c0 = time.perf_counter(), time.process_time()
    fit = fit_ward(smp, **(fit_kwargs or {}))
    out["ward_seconds"] = time.perf_counter() - t0
    out["ward_cpu_seconds"] = time.process_time() - c0
    e = np.degrees(angular_error(fit.normal, g))
    out["ward"] = float(e.mean())
    out["ward_median"] = float(np.median(e))
    out["ward_p95"] = float(np.percentile(e, 95))
    log(f"(c) Ward + Lambert fit with free frame: mean {out['ward']:.2f} deg, median "
        f"{out['ward_median']:.2f}, 95th percentile {out['ward_p95']:.2f}; "
        f"fit time {out['ward_seconds']:.1f} s wall, {out['ward_cpu_seconds']:.1f} s CPU, for "
        f"{smp.n_texels} pixels x {cap.n_images} images")
    log(f"    median alpha_x {np.median(fit.alpha_x):.3f}, alpha_y {np.median(fit.alpha_y):.3f}, "
        f"rho_s (gray) {np.median(fit.rho_s.mean(1)):.3f}, rho_d {np.median(fit.rho_d, 0).round(3)}; "
        f"converged {fit.converged.mean():.1%}")
    lobe = fit.rho_s.mean(1) > 0.01
    if lobe.any():
        log(f"    {int(lobe.sum())} pixels with a fitted lobe (rho_s > 0.01): median alpha "
            f"{np.median(np.sqrt(fit.alpha_x[lobe] * fit.alpha_y[lobe])):.3f}, anisotropy "
            f"{np.median(fit.anisotropy[lobe]):.2f}, rho_s {np.median(fit.rho_s[lobe].mean(1)):.3f}, "
            f"normal error {e[lobe].mean():.2f} deg")
    return out


def decompose_check(data, iterations, log=print):
    """The whole pipeline (decompose, normals auto: on for DiLiGenT, with the Section 5
    alternation): the tree's normals against Normal_gt, the error trace and the time."""
    from ist_addon.decompose import Options, decompose
    data = Path(data)
    cap = load_capture(data)
    g = _load_mat(data / "Normal_gt.mat", "Normal_gt").reshape(-1, 3)
    inside = cap.mask.reshape(-1) > 0
    t0 = time.perf_counter()
    tree = decompose(cap, Options(normal_iterations=iterations))
    seconds = time.perf_counter() - t0
    e = np.degrees(angular_error(tree.normals.reshape(-1, 3)[inside], g[inside]))
    rec = tree.errors["normals"]
    log(f"(d) decompose (K={tree.n_terms}, {iterations} normal iteration(s) allowed): tree normals "
        f"mean {e.mean():.2f} deg, median {np.median(e):.2f}; alternation ran {rec['iterations']}, "
        f"kept state {rec['kept']}, error trace "
        + " -> ".join(f"{x:.5g}" for x in rec["trace"]) + f"; {seconds:.0f} s")
    return {"decompose": float(e.mean()), "decompose_seconds": seconds, "normals_record": rec}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="DiLiGenT object folder (e.g. diligent-ball)")
    ap.add_argument("--subsample", type=int, default=0,
                    help="evaluate only this many random masked pixels (0 = all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trim-dark", type=float, default=0.2)
    ap.add_argument("--trim-bright", type=float, default=0.1)
    ap.add_argument("--max-ward-error", type=float, default=None,
                    help="exit with status 1 if the Ward fit's mean error (deg) exceeds this")
    ap.add_argument("--decompose", action="store_true",
                    help="also run decompose on the capture and score the tree's normals")
    ap.add_argument("--normal-iterations", type=int, default=3)
    a = ap.parse_args(argv)
    try:
        out = run_check(a.data, a.subsample, a.seed, (a.trim_dark, a.trim_bright))
        if a.decompose:
            out.update(decompose_check(a.data, a.normal_iterations))
    except ISTError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.max_ward_error is not None and out["ward"] > a.max_ward_error:
        print(f"FAIL: Ward fit mean error {out['ward']:.2f} > {a.max_ward_error:.2f} deg")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
