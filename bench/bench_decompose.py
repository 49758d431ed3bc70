"""Decompose benchmark (shade-tree issue): a 256 x 256, 400-image capture end to end.

Generates once (cached under build/bench_cache/, ignored by git) a synthetic capture
with 4 materials (ist_addon.synth preset 'demo' at 256 x 256, 400 images), then runs
`python -m ist_addon decompose CAPTURE -o OUT.ist` with the default options in a fresh
child process, REPEATS times. Reports the median wall time, each run's stage times
(from its JSON progress) and the child's peak RSS (ru_maxrss of the child).
Goals: at most 60 s on 2 cores, peak RSS at most 2 GB. The last line is
`bench-decompose: seconds=<s> rss=<MiB>`.
"""

import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_cache import CACHE, cached_synth  # noqa: E402

SIZE, N_IMAGES, SEED = 256, 400, 0
REPEATS = int(os.environ.get("IST_BENCH_REPEATS", "3"))
CAPTURE = CACHE / f"decompose-{SIZE}-{N_IMAGES}-s{SEED}"


def ensure_capture():
    cached_synth(CAPTURE, preset="demo", size=(SIZE, SIZE), n_images=N_IMAGES,
                 seed=SEED)


def run_once(out):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "ist_addon", "decompose", str(CAPTURE), "-o", str(out),
                           "--progress", "json", "--force"], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"decompose failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    # Seconds per stage: from each stage's first progress record to the next stage's.
    firsts = {}
    for line in proc.stderr.splitlines():
        if line.startswith("{"):
            rec = json.loads(line)
            firsts.setdefault(rec["stage"], rec["elapsed"])
    names = list(firsts)
    ends = [firsts[n] for n in names[1:]] + [wall]
    stages = {n: e - firsts[n] for n, e in zip(names, ends)}
    return wall, proc.stdout, stages


def main():
    ensure_capture()
    walls = []
    tmp = Path(tempfile.mkdtemp(prefix="ist-bench-"))
    try:
        for r in range(REPEATS):
            wall, summary, stages = run_once(tmp / "t.ist")
            walls.append(wall)
            print(f"  run {r + 1}/{REPEATS}: {wall:.1f} s (" +
                  ", ".join(f"{n} {t:.1f}" for n, t in stages.items()) + ")")
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
        print(summary.rstrip())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    med = statistics.median(walls)
    print(f"decompose {SIZE}x{SIZE}, {N_IMAGES} images, default options: median {med:.1f} s "
          f"of {REPEATS} runs (goal <= 60 s), peak RSS {rss:.0f} MiB (goal <= 2048 MiB); "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"bench-decompose: seconds={med:.1f} rss={rss:.0f}")


if __name__ == "__main__":
    main()
