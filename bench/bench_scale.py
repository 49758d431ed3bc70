"""Paper-scale benchmark (issue 16): Tree 3 on a 512 x 512, 2,000-image capture.

Makes once (cached under build/bench_cache/, ignored by git; IST_BENCH_CACHE moves it)
a synthetic capture at the paper's scale (Section 3: ~500 x 500 texels, thousands of
measurements): ist_addon.synth preset 'demo' (four materials, an embossed normal map)
at 512 x 512 with 2,000 half-float EXR images, and prints the time that took. Then
runs `python -m ist_addon decompose --normals on` on it end to end in a subprocess
(with `--scheduler S`, or $SCHEDULER; by default `processes`, a pool of 2 local processes,
the mode for this scale on one machine; `none` runs it in one process), and measures the wall time and the peak
RSS of the whole run (resource.getrusage(RUSAGE_CHILDREN)) and the mean angle between
the tree's normals and the true ones over the mask.

    python bench/bench_scale.py                   # the whole capture
    python bench/bench_scale.py --crop 128        # 128 x 128 texels of it (CROP_AT)
    python bench/bench_scale.py --crop 128 --code /tmp/base   # another checkout's code

The last line is
`bench-scale: seconds=<s> rss=<MiB> normal_err=<deg> workers=<n> rss_per_worker=<MiB>`
(in process: workers=1 and rss_per_worker=rss; rss is the largest process's peak).
"""

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_cache import CACHE, cached_synth  # noqa: E402

SIZE, N_IMAGES, SEED = 512, 2000, 0
CAPTURE = CACHE / f"scale-{SIZE}-{N_IMAGES}-s{SEED}"
CROP_AT = (64, 352)     # the crop's first row and column: all four materials, 19-33% each


def ensure_capture():
    cached_synth(CAPTURE, preset="demo", size=(SIZE, SIZE), n_images=N_IMAGES, normals=True,
                 fmt="exr-half", seed=SEED)


def crop_capture(src, n):
    """n x n texels of the capture `src` from CROP_AT as a capture of their own (cached
    beside it): the same images cropped, the same directions, truth cropped."""
    from ist_addon.atomic import replace_folder, write_json
    from ist_addon.imageio import read_pixels, write_exr
    from ist_addon.synth import write_half_exr
    dst = src.parent / f"{src.name}-crop{n}"
    if (dst / "capture.json").is_file():
        return dst
    doc = json.loads((src / "capture.json").read_text())
    r0, c0 = CROP_AT
    t = time.perf_counter()

    def build(tmp):
        (tmp / "images").mkdir()
        for e in doc["images"]:
            rgb = read_pixels(src / e["file"]).rgb[r0:r0 + n, c0:c0 + n]
            write_half_exr(tmp / e["file"], rgb)
        shutil.copytree(src / "truth", tmp / "truth")
        for f in (tmp / "truth").rglob("*.exr"):
            write_exr(f, read_pixels(f).rgb[r0:r0 + n, c0:c0 + n])
        write_json(tmp / "capture.json", dict(doc, size_m=[s * n / SIZE for s in doc["size_m"]]))

    replace_folder(dst, build, force=True)
    print(f"crop: wrote {dst} in {time.perf_counter() - t:.1f} s")
    return dst


def decompose(capture, out, code, scheduler):
    """Run decompose --normals on in a subprocess with the code of `code`: (seconds,
    peak RSS MiB of the largest process of the run)."""
    cmd = [sys.executable, "-m", "ist_addon", "decompose", str(capture), "-o", str(out),
           "--normals", "on", "--force", "--progress", "json"]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    env = dict(os.environ, PYTHONPATH=str(code))
    log = out.with_suffix(".log")           # the run's progress records, one JSON line each
    print(f"decompose: {' '.join(cmd[1:])} (progress in {log})", flush=True)
    t = time.perf_counter()
    with open(log, "w") as err:
        proc = subprocess.run(cmd, cwd=code, env=env, stdout=subprocess.PIPE, stderr=err, text=True)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        sys.exit(f"decompose failed ({proc.returncode}):\n{log.read_text()[-3000:]}")
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    print(proc.stdout, end="")
    m = re.search(r"workers=(\d+) rss_per_worker=(\d+) MiB \(peak of the largest; each: ([\d, ]+)\)",
                  proc.stdout)
    workers = (1, rss, []) if m is None else (int(m[1]), float(m[2]),
                                              [float(x) for x in m[3].split(",")])
    return seconds, rss, workers


def normal_error(tree_path, capture):
    """Mean angle (degrees) between the tree's normals and truth/normals.exr over the mask."""
    from ist_addon.capture import load_capture
    from ist_addon.imageio import read_pixels
    from ist_addon.istfile import load_tree
    from ist_addon.normals import angular_error
    tree = load_tree(tree_path)
    truth = read_pixels(capture / "truth" / "normals.exr").rgb
    mask = load_capture(capture).mask
    err = np.degrees(angular_error(tree.normals[mask].astype(np.float64),
                                   truth[mask].astype(np.float64)))
    return float(err.mean()), float(np.median(err)), tree.errors.get("normals", {})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--crop", type=int, default=0, help="run on N x N texels from CROP_AT")
    ap.add_argument("--code", type=Path, default=ROOT, help="checkout whose code runs decompose")
    ap.add_argument("--scheduler", default=os.environ.get("SCHEDULER") or "processes",
                    help="passed to decompose --scheduler (default: $SCHEDULER, else processes: "
                         "a pool of 2 local processes; none: in this process)")
    args = ap.parse_args()
    ensure_capture()
    cap = crop_capture(CAPTURE, args.crop) if args.crop else CAPTURE
    scheduler = args.scheduler
    out = CACHE / f"{cap.name}.{args.code.name or 'code'}.ist"
    seconds, rss, (workers, rss_worker, each) = decompose(cap, out, args.code.resolve(), scheduler)
    err, med, rec = normal_error(out, cap)
    print(f"decompose --normals on {cap.name} ({args.code}): {seconds:.1f} s, peak RSS "
          f"{rss:.0f} MiB (the largest process; with the workers' peaks at most "
          f"{rss + sum(sorted(each)[-workers:]):.0f} MiB together), normal error mean {err:.3f} "
          f"deg (median {med:.3f}); alternation {rec.get('iterations')} iteration(s), kept "
          f"{rec.get('kept')}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"bench-scale: seconds={seconds:.1f} rss={rss:.0f} normal_err={err:.3f} "
          f"workers={workers} rss_per_worker={rss_worker:.0f}")


if __name__ == "__main__":
    main()
