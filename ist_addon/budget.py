"""Memory a run needs, estimated from the image headers before any allocation, and the
memory the machine has: a run that cannot fit is refused with one message instead of
dying in a MemoryError (or the OOM killer) after minutes.

The estimates are peak resident set sizes, calibrated against ru_maxrss of real runs
(figures above COEFF). They are meant to be a little high, never several times too low.

available_bytes(): Linux /proc/meminfo MemAvailable (and a cgroup v2 memory.max or an
address-space rlimit when lower), Windows GlobalMemoryStatusEx, macOS hw.memsize
(total: only what can never fit is refused), else os.sysconf; None when unknown (no
check).
"""

import ctypes
import os
import sys

from .errors import ISTError

GiB = float(1 << 30)
MiB = float(1 << 20)

# Calibration: peak RSS (ru_maxrss) of `decompose --terms 3` on synthetic captures
# (python -m ist_addon synth), 2-core Linux, numpy 1.26; tests/test_capture_hardening.py
# keeps the estimate above each and below 1.5x it:
#   128x128 x 100 images, distant:           818 MiB     256x256 x 100:    903 MiB
#   192x192 x 300 images, distant:           965 MiB     96x96 x 80 point:  652 MiB
#   64x64 x 60 --normals on:                 677 MiB     128x128 x 100 --normals on: 733 MiB
#   64x64 x 60 --grid anisotropic:          3184 MiB
# Terms: a fixed BASE (interpreter, numpy, scipy, OIIO, the grid's full rows and levels:
# 16 full anisotropic rows are 1.8M cells each), bytes per texel per matrix column
# (observations mode: V, C and their accumulators; grid mode: the splat sums W, WV),
# per texel per image, per pixel of one image read; with frames, alternate.frames_bytes
# (one block's Section 5 samples, the gray observations kept for the refinement).
COEFF = {
    "base": 800 * MiB,
    "base_grid": 650 * MiB,
    "base_aniso": 3300 * MiB,
    "sub_obs": 14.0,
    "sub_grid": 30.0,
    "grid_texel": 600.0,
    "texel_image": 14.0,
    "image": 40.0,
    "pooled": 160.0,      # per texel-image with pooled samples (pooled.py; an estimate:
                          # raw samples 48 B, the pooled ones 24 B, the steps' (S, K) arrays)
    "pooled_splat": 200.0,  # the isotropic bases' splatted sums alone (pooled.splat_stats;
                            # measured 150 B on the DiLiGenT ball, 200 B at 128x128 x 100)
}


class MemoryBudgetError(ISTError):
    """A run would need more memory than the machine has. `problem` has no file name."""

    def __init__(self, what, problem):
        self.problem = problem
        super().__init__(f"{what}: {problem}")


# ---------------------------------------------------------------- available memory

def _meminfo():
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup():
    """Room left under a cgroup v2 memory limit (containers), or None."""
    try:
        with open("/sys/fs/cgroup/memory.max") as fh:
            limit = fh.read().strip()
        if limit == "max":
            return None
        with open("/sys/fs/cgroup/memory.current") as fh:
            current = int(fh.read().strip())
        return max(0, int(limit) - current)
    except (OSError, ValueError):
        return None


def _rlimit():
    """Room left under `ulimit -v` (RLIMIT_AS), or None."""
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft == resource.RLIM_INFINITY:
            return None
        with open("/proc/self/statm") as fh:
            vsize = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        return max(0, soft - vsize)
    except (ImportError, OSError, ValueError, AttributeError):
        return None


def _windows():
    class MEMORYSTATUSEX(ctypes.Structure):
        _fields_ = [("dwLength", ctypes.c_ulong), ("dwMemoryLoad", ctypes.c_ulong),
                    ("ullTotalPhys", ctypes.c_ulonglong), ("ullAvailPhys", ctypes.c_ulonglong),
                    ("ullTotalPageFile", ctypes.c_ulonglong), ("ullAvailPageFile", ctypes.c_ulonglong),
                    ("ullTotalVirtual", ctypes.c_ulonglong), ("ullAvailVirtual", ctypes.c_ulonglong),
                    ("ullAvailExtendedVirtual", ctypes.c_ulonglong)]
    try:
        st = MEMORYSTATUSEX()
        st.dwLength = ctypes.sizeof(MEMORYSTATUSEX)
        if ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(st)):
            return int(st.ullAvailPhys)
    except (AttributeError, OSError):
        pass
    return None


def _macos():
    try:
        libc = ctypes.CDLL("libc.dylib")
        size = ctypes.c_uint64(0)
        n = ctypes.c_size_t(ctypes.sizeof(size))
        if libc.sysctlbyname(b"hw.memsize", ctypes.byref(size), ctypes.byref(n), None, 0) == 0:
            return int(size.value)
    except (AttributeError, OSError):
        pass
    return None


def _sysconf():
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def available_bytes():
    """Bytes this process can still allocate without swapping, or None when unknown."""
    if sys.platform.startswith("linux"):
        found = [v for v in (_meminfo() or _sysconf(), _cgroup(), _rlimit()) if v is not None]
        return min(found) if found else None
    if sys.platform == "win32":
        return _windows()
    if sys.platform == "darwin":
        return _macos()
    return _sysconf()


# ---------------------------------------------------------------- estimates

def load_bytes(width, height):
    """Reading a capture and one of its images: the mask and one image's buffers."""
    return int(width) * int(height) * (1 + COEFF["image"])


def decompose_bytes(capture, opts, use_frames, n_rows):
    """Peak bytes of `decompose` on a capture with (validated) options: the subsampled
    matrix of every mask texel (Section 4.4.2), the full rows, one image, and with frames
    the Section 5 samples of every texel and image."""
    import numpy as np
    t = int(np.count_nonzero(capture.mask))
    n_img = capture.n_images
    grid_mode = use_frames or not (capture.all_distant and capture.planar)
    cols = 3 * (opts.n_columns if grid_mode else min(opts.n_columns, n_img))
    need = COEFF["base_aniso" if opts.grid == "anisotropic" else "base_grid" if grid_mode else "base"]
    need += load_bytes(capture.width, capture.height)
    if grid_mode:
        need += t * (cols * COEFF["sub_grid"] + COEFF["grid_texel"])
    else:
        need += t * cols * COEFF["sub_obs"]
    need += n_rows * 3 * n_img * 8          # full rows in observations mode (small)
    need += t * n_img * COEFF["texel_image"]
    if use_frames:
        from .alternate import frames_bytes
        need += frames_bytes(capture)
        from . import pooled
        if pooled.feeds_bases(opts.grid, opts.color_on, use_frames, capture.planar, t, n_img):
            need += t * n_img * COEFF["pooled" if pooled.corners(opts.grid) == 1 else "pooled_splat"]
    return int(need)


def _size(b):
    return f"{b / GiB:.1f} GiB" if b >= GiB else f"{b / MiB:.0f} MiB"


def check(need, what, hint, available=None):
    """Refuse (MemoryBudgetError) when `need` bytes exceed the available memory; no check
    when that is unknown."""
    have = available_bytes() if available is None else available
    if have is None or need <= have:
        return
    raise MemoryBudgetError(what, f"needs about {_size(need)} of memory but only {_size(have)} is "
                                  f"available; {hint}")


def check_decompose(capture, opts, available=None):
    """decompose(): refuse a run that cannot fit, before any allocation, naming the options
    that lower it."""
    from .decompose import ANISO_ROWS
    opts = opts.validate()
    use_frames = opts.normals == "on" or (opts.normals == "auto" and not capture.planar)
    aniso = opts.grid == "anisotropic"
    n_rows = min(opts.n_rows, ANISO_ROWS) if aniso else opts.n_rows
    need = decompose_bytes(capture, opts, use_frames, n_rows)
    t = int(capture.mask.sum())
    hints = ["a smaller capture (crop or downscale the images, or a mask.png that keeps fewer "
             "texels)"]
    if use_frames and capture.planar:
        hints.append("--normals off")
    if aniso:
        hints.append("--grid isotropic")
    if capture.n_images > 50 and use_frames:
        hints.append("fewer images")
    check(need, f"{capture.path}: decompose of {t:,} texels x {capture.n_images} images "
                f"({'normals on, ' if use_frames else ''}{opts.grid} grid)",
          "lower it with " + " or ".join(hints), available)
