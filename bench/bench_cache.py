"""The benchmarks' synthetic captures, made once under build/bench_cache/ (git-ignored;
IST_BENCH_CACHE moves it) and reused by later runs."""

import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CACHE = Path(os.environ.get("IST_BENCH_CACHE", ROOT / "build" / "bench_cache"))


def cached_synth(path, **make_kwargs):
    """The capture folder `path`, written by ist_addon.synth.make_capture(**make_kwargs)
    unless a complete one is there already."""
    if (path / "capture.json").is_file():
        print(f"capture: cached {path}")
        return
    from ist_addon.synth import make_capture
    CACHE.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    make_capture(path, force=True, **make_kwargs)
    print(f"capture: wrote {path} in {time.perf_counter() - t:.1f} s")
