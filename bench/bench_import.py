"""Import benchmark: decoding vs building the reflectance matrix (Section 4.4.2).

Generates once (cached under build/bench_cache/, ignored by git; ~3 GB, ~5 min) a
synthetic 512 x 512, 2,000-image half-float EXR capture (ist_addon.synth preset 'bench',
the paper's scale, issue 16), then:

(a) decodes the 2,000 images once with OpenImageIO to float32 pixels, the way
    imageio.read_pixels does (half read at its type, widened by numpy: cheaper than
    OIIO's float conversion, which is timed and printed too);
(b) imports it in a fresh child process: load_capture + the reflectance matrix in the
    default mode (observations mode, since every light and camera is distant over a
    flat sample) with the Section 4.4.2 subsampling: ~50 observation columns (x RGB)
    for all 262,144 texels and full rows for 100 random texels (matrix.subsample, in
    blocks of texel rows: each block reads only its rows of each image it needs);
(c) the same import on the first 1,000 images (a second manifest in the same folder)
    for peak memory.

(a) and (b) are repeated REPEATS times, interleaved, and the median of each is used
(the machine may be shared); the per-run ratios are printed too.
Peak RSS is the child's VmHWM (from /proc/self/status, falling back to ru_maxrss).
Goals: import/decode <= 2 and peak RSS not growing with the image count.  The last
line is `bench-import: import/decode=<ratio> rss1000=<MiB> rss2000=<MiB>`.
"""

import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SIZE, N_IMAGES, SEED = 512, 2000, 0
HALF = N_IMAGES // 2
REPEATS = int(os.environ.get("IST_BENCH_REPEATS", "3"))
CACHE = Path(os.environ.get("IST_BENCH_CACHE", ROOT / "build" / "bench_cache"))
CAPTURE = CACHE / f"capture-{SIZE}-{N_IMAGES}-s{SEED}"


def _peak_rss_mib():
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(manifest):
    import numpy as np
    from ist_addon.capture import load_capture
    from ist_addon.matrix import subsample
    c0 = time.process_time()
    t0 = time.perf_counter()
    cap = load_capture(manifest)
    t1 = time.perf_counter()
    sub, full = subsample(cap, n_columns=50, n_rows=100, seed=0)
    t2 = time.perf_counter()
    c2 = time.process_time()
    print(json.dumps({
        "n_images": cap.n_images, "load_s": t1 - t0, "matrix_s": t2 - t1, "import_s": t2 - t0,
        "import_cpu_s": c2 - c0,
        "mode": sub.mode, "sub_shape": list(sub.V.shape), "full_shape": list(full.V.shape),
        "sub_conf_mean": float(np.mean(sub.C)), "peak_rss_mib": _peak_rss_mib()}))


def ensure_capture():
    from ist_addon.synth import make_capture
    stamp = CAPTURE / "capture.json"
    if stamp.is_file() and len(list((CAPTURE / "images").glob("*.exr"))) == N_IMAGES:
        print(f"capture: cached {CAPTURE}")
    else:
        CACHE.mkdir(parents=True, exist_ok=True)
        free = shutil.disk_usage(CACHE).free
        if free < 5 << 30:
            sys.exit(f"bench-import: only {free / 2**30:.1f} GiB free under {CACHE}; need 5 GiB")
        t = time.perf_counter()
        last = [0.0]

        def progress(d, n):
            if time.perf_counter() - last[0] > 5 or d == n:
                last[0] = time.perf_counter()
                print(f"  generating {d}/{n}", flush=True)
        print(f"capture: generating {SIZE}x{SIZE}x{N_IMAGES} half EXR in {CAPTURE} "
              f"({free / 2**30:.0f} GiB free)", flush=True)
        make_capture(CAPTURE, preset="bench", size=SIZE, n_images=N_IMAGES, seed=SEED,
                     fmt="exr-half", force=True, progress=progress)
        print(f"capture: generated in {time.perf_counter() - t:.1f} s")
    doc = json.loads((CAPTURE / "capture.json").read_text())
    half = dict(doc, images=doc["images"][:HALF], name=f"{doc['name']}-{HALF}")
    m_half = CAPTURE / f"capture-{HALF}.json"
    from ist_addon.atomic import write_file
    write_file(m_half, json.dumps(half, indent=1))
    size = sum(p.stat().st_size for p in (CAPTURE / "images").glob("*.exr"))
    print(f"capture: {N_IMAGES} images, {size / 2**20:.0f} MiB on disk")
    return CAPTURE / "capture.json", m_half, [CAPTURE / i["file"] for i in doc["images"]]


def decode_all(files, native=True):
    """Plain decode of every image to float32 pixels.  native: read at the file's type
    (half) and widen with numpy, the cheapest way and the one imageio.read_pixels uses;
    else OIIO's own float conversion."""
    import numpy as np
    import OpenImageIO as oiio
    t = time.perf_counter()
    c = time.process_time()
    total = 0.0
    for f in files:
        inp = oiio.ImageInput.open(str(f))
        if inp is None:
            sys.exit(f"bench-import: cannot open {f}: {oiio.geterror()}")
        spec = inp.spec()
        fmt = "half" if native and str(spec.format) == "half" else "float"
        px = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, fmt)).astype(np.float32, copy=False)
        inp.close()
        total += float(px[0, 0, 0])                      # touch the pixels
    return time.perf_counter() - t, time.process_time() - c


def run_child(manifest):
    r = subprocess.run([sys.executable, __file__, "--child", str(manifest)], capture_output=True,
                       text=True, cwd=ROOT)
    if r.returncode != 0:
        sys.exit(f"bench-import: child failed on {manifest}:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    import numpy as np
    m_all, m_half, files = ensure_capture()
    decode_all(files[:20])                                   # warm the OIIO plugin
    decs, dcpu, fdecs, runs = [], [], [], []
    for i in range(REPEATS):
        d, dc = decode_all(files)
        decs.append(d)
        dcpu.append(dc)
        runs.append(run_child(m_all))
        fdecs.append(decode_all(files, native=False)[0])
        print(f"  run {i + 1}/{REPEATS}: decode {d:.2f} s (cpu {dc:.2f} s; OIIO float "
              f"conversion {fdecs[-1]:.2f} s), import {runs[-1]['import_s']:.2f} s "
              f"(cpu {runs[-1]['import_cpu_s']:.2f} s), ratio {runs[-1]['import_s'] / d:.2f}",
              flush=True)
    dec = float(np.median(decs))
    r_all = sorted(runs, key=lambda r: r["import_s"])[len(runs) // 2]       # the median run
    rss_all = max(r["peak_rss_mib"] for r in runs)
    print(f"(a) decode {len(files)} images with OpenImageIO at their type, widened to float32: "
          f"median {dec:.2f} s ({1000 * dec / len(files):.1f} ms/image); with OIIO's float "
          f"conversion: median {float(np.median(fdecs)):.2f} s")
    print(f"(b) import {N_IMAGES} (load_capture + subsample, mode {r_all['mode']}): median "
          f"{r_all['import_s']:.2f} s (load {r_all['load_s']:.2f} s, matrix {r_all['matrix_s']:.2f} s, "
          f"{1000 * r_all['import_s'] / r_all['n_images']:.1f} ms/image); V_sub {r_all['sub_shape']}, "
          f"full rows {r_all['full_shape']}, mean C {r_all['sub_conf_mean']:.3f}; "
          f"peak RSS {rss_all:.0f} MiB")
    r_half = run_child(m_half)
    print(f"(c) import {HALF}: {r_half['import_s']:.2f} s; V_sub {r_half['sub_shape']}, full rows "
          f"{r_half['full_shape']}; peak RSS {r_half['peak_rss_mib']:.0f} MiB")
    out_mib = 2 * 4 * (r_all['sub_shape'][0] * r_all['sub_shape'][1]
                       + r_all['full_shape'][0] * r_all['full_shape'][1]) / 2**20
    print(f"    output V + C: {out_mib:.0f} MiB; one 512x512 RGB float32 image: "
          f"{SIZE * SIZE * 3 * 4 / 2**20:.0f} MiB")
    cpu_ratio = float(np.median([r["import_cpu_s"] for r in runs]) / np.median(dcpu))
    ratios = [r["import_s"] / d for r, d in zip(runs, decs)]
    print(f"    per-run ratios {', '.join(f'{x:.2f}' for x in ratios)}; CPU-time ratio (user+sys, "
          f"medians of {REPEATS}): {cpu_ratio:.2f}; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    ratio = r_all["import_s"] / dec
    print(f"bench-import: import/decode={ratio:.2f} rss{HALF}={r_half['peak_rss_mib']:.0f} "
          f"rss{N_IMAGES}={rss_all:.0f}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        child(sys.argv[2])
    else:
        main()
