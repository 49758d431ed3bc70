"""Fidelity where it is still weak (issue 15): the figures of `make bench-fidelity`.

1. aniso_sep (section 1): the virtual gantry's aniso4 sample (tools/virtual_gantry.py
   --sample aniso4: light wood, dark wood, clear lacquer and a brushed-aluminium inlay,
   Cycles' anisotropic GGX, whose tangent swirls), 48 x 48 texels, a 12 x 24 plan
   (make_plan, seed 0), decomposed with --terms 4 --normals on, on the isotropic grid and
   on --grid anisotropic. Per run: matched separation (tools/roundtrip.matched_correlations,
   the mean Pearson r of each true mask with its weight map), the inlay's r, the mean
   tangent error where the material is >= 90% aluminium (normals.fit.tangent_error, deg),
   and the held-out relative RMS of `python -m ist_addon heldout CAPTURE --every 6`
   with the same options. aniso_sep is the anisotropic-grid run's separation (Tree 3 on
   the grid made for such materials, whose weights come from pooled samples: pooled.py);
   the isotropic-grid run is printed beside it.
2. roundtrip_1d, worst_shot (section 2): tools/roundtrip.py at its defaults (24 x 24
   texels, 12 views x 24 lights = 288 training shots, 16 held-out shots, K=3, 1d) for
   seeds 0, 1, 2: the Cycles node tree's held-out relative RMS, median of the 3 seeds,
   and the worst single held-out shot over the 3 seeds.
3. auto_k (section 3): bench/bench_terms.py --no-old, its count of captures where
   --terms auto finds the true K.

Cached under build/bench_cache (bench_cache.py): the aniso4 capture (it depends on the
gantry only), and the trees and JSON figures under fidelity-<code key>/, the key a hash of
the sources they depend on (ist_addon, node_groups, tools/roundtrip.py and
tools/virtual_gantry.py), so a change of the method recomputes them; --fresh recomputes
everything. The last line is
`bench-fidelity: aniso_sep=<x> roundtrip_1d=<y> worst_shot=<z> auto_k=<a>/<b>`.

    .venv/bin/python bench/bench_fidelity.py [--fresh] [--seeds 0 1 2]
"""

import argparse
import hashlib
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tools"))

from bench_cache import CACHE  # noqa: E402

PY = sys.executable
ANISO = {"size": 48, "views": 12, "lights": 24, "samples": 2, "seed": 0}
RUNS = {"isotropic": ["--terms", "4", "--normals", "on"],
        "anisotropic": ["--terms", "4", "--normals", "on", "--grid", "anisotropic"]}
EVERY = 6
INLAY = 3                 # aniso4's brushed aluminium: truth/masks/03.exr
PURE = 0.9                # "where the material is anisotropic": its mask >= 0.9


def code_key():
    """12 hex digits of the SHA-256 of the sources the figures depend on."""
    h = hashlib.sha256()
    files = sorted([*ROOT.glob("ist_addon/**/*.py"), *ROOT.glob("node_groups/**/*.py"),
                    ROOT / "tools" / "roundtrip.py", ROOT / "tools" / "virtual_gantry.py"])
    for f in files:
        h.update(str(f.relative_to(ROOT)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]


RESULTS = CACHE / f"fidelity-{code_key()}"


def sh(args, log):
    """Run a command (list) from the repo root; its output goes to `log`; raise on failure."""
    t = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.run([str(a) for a in args], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode
    if rc:
        raise SystemExit(f"bench-fidelity: {' '.join(map(str, args[:3]))} ... failed ({rc}); see {log}")
    return time.perf_counter() - t


def aniso_capture(fresh):
    """The section 1 capture folder (rendered once by the virtual gantry)."""
    a = ANISO
    path = CACHE / f"aniso4_{a['size']}px_{a['views']}x{a['lights']}_s{a['seed']}"
    if (path / "capture.json").is_file() and not fresh:
        print(f"capture: cached {path}")
        return path
    from ist_addon.acquire.plan import make_plan, save_plan
    CACHE.mkdir(parents=True, exist_ok=True)
    plan = CACHE / f"{path.name}.plan.json"
    save_plan(make_plan(a["views"], a["lights"], seed=a["seed"]), plan, force=True)
    s = sh([PY, "tools/virtual_gantry.py", "--plan", plan, "--out", path, "--size", a["size"],
            "--samples", a["samples"], "--seed", a["seed"], "--sample", "aniso4", "--force",
            "--quiet"], CACHE / f"{path.name}.log")
    print(f"capture: rendered {path} in {s:.0f} s")
    return path


def read_truth(cap):
    from ist_addon.imageio import read_pixels
    from roundtrip import load_truth
    t = cap / "truth"
    return (load_truth(cap), read_pixels(t / "tangents.exr").rgb, read_pixels(t / "normals.exr").rgb)


def tree_figures(tree, masks, t_true, n_true):
    """Separation, the inlay's r and tangent error of one tree against the truth."""
    from ist_addon.normals import tangent_error
    from roundtrip import matched_correlations
    w = tree.weights.mean(axis=-1)
    sep = matched_correlations(w, masks)
    pure = masks[INLAY] >= PURE
    fig = {"separation": float(np.mean([r for *_, r in sep])),
           "per_mask": [{"mask": i, "weight": j, "r": round(r, 4)} for i, j, r in sep],
           "inlay_r": float(sep[INLAY][2]), "inlay_texels": int(pure.sum())}
    # the other weight maps' correlation with the inlay mask: a split inlay shows here
    fig["inlay_r_all"] = [round(float(np.corrcoef(masks[INLAY].ravel(), wk.ravel())[0, 1]), 3)
                          for wk in w]
    if tree.tangents is not None:
        err = np.degrees(tangent_error(tree.tangents, t_true, n_true))[pure]
        fig["tangent_err_deg"] = {"mean": float(err.mean()), "median": float(np.median(err)),
                                  "max": float(err.max())}
    fig["normals"] = {k: v for k, v in (tree.errors.get("normals") or {}).items()
                      if k in ("trace", "kept", "refined_texels", "angles", "iterations")}
    return fig


def aniso_run(cap, name, flags, fresh, truth):
    """Decompose and heldout of one option set (cached: the tree folder and the JSON)."""
    from ist_addon.istfile import load_tree
    RESULTS.mkdir(parents=True, exist_ok=True)
    ist = RESULTS / f"{cap.name}_{name}.ist"
    held = RESULTS / f"{cap.name}_{name}_heldout{EVERY}.json"
    if fresh or not (ist / "tree.json").is_file():
        s = sh([PY, "-m", "ist_addon", "decompose", cap, "-o", ist, *flags, "--no-pbr", "--force",
                "--progress", "none"], RESULTS / f"{ist.name}.log")
        print(f"decompose {name}: {s:.0f} s")
    if fresh or not held.is_file():
        s = sh([PY, "-m", "ist_addon", "heldout", cap, "--every", EVERY, *flags, "--no-pbr",
                "--json", held, "--force", "--progress", "none"], RESULTS / f"{held.stem}.log")
        print(f"heldout {name}: {s:.0f} s")
    fig = tree_figures(load_tree(ist), *truth)
    h = json.loads(held.read_text())["models"]["tree"]
    fig["heldout"] = {k: h[k] for k in ("relative", "bright_relative", "median_image", "worst_image")
                      if k in h}
    return fig


def roundtrip_seed(seed, fresh):
    """tools/roundtrip.py at its defaults for one seed (cached JSON)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"roundtrip_defaults_s{seed}.json"
    if fresh or not out.is_file():
        s = sh([PY, "tools/roundtrip.py", "--seed", seed, "--json", out, "--quiet"],
               RESULTS / f"{out.stem}.log")
        print(f"roundtrip seed {seed}: {s:.0f} s")
    return json.loads(out.read_text())


def auto_k():
    """(correct, cases) from bench_terms.py --no-old's last line."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    log = RESULTS / "bench_terms.log"
    sh([PY, "bench/bench_terms.py", "--no-old"], log)
    last = log.read_text().strip().splitlines()[-1]
    m = re.fullmatch(r"bench-terms: correct=(\d+)/(\d+)", last)
    if not m:
        raise SystemExit(f"bench-fidelity: unexpected bench_terms last line {last!r}")
    return int(m.group(1)), int(m.group(2))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fresh", action="store_true", help="recompute the cached captures and figures")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="round-trip seeds")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()

    cap = aniso_capture(a.fresh)
    truth = read_truth(cap)
    aniso = {}
    for name, flags in RUNS.items():
        f = aniso_run(cap, name, flags, a.fresh, truth)
        aniso[name] = f
        te, h, nan = f.get("tangent_err_deg", {}), f["heldout"], float("nan")
        print(f"aniso4 {name:11s} ({' '.join(flags)}): separation {f['separation']:.3f} "
              f"(per mask {[m['r'] for m in f['per_mask']]}), inlay r {f['inlay_r']:.3f}, "
              f"inlay vs every weight map {f['inlay_r_all']}, tangent error on "
              f"{f['inlay_texels']} inlay texels mean {te.get('mean', nan):.1f} / "
              f"median {te.get('median', nan):.1f} deg, held-out relative RMS "
              f"{h['relative']:.3f} (brightest 2% {h.get('bright_relative', nan):.3f}, "
              f"median image {h.get('median_image', nan):.3f})", flush=True)
        print(f"  alternation: {f['normals']}")

    rts = [roundtrip_seed(s, a.fresh) for s in a.seeds]
    rel = [r["levels"]["1d"]["relative"] for r in rts]
    num = [r["levels"]["1d"]["numpy_relight"]["relative"] for r in rts]
    worst = [max(r["levels"]["1d"]["per_shot_relative"]) for r in rts]
    for s, r, n, w, rt in zip(a.seeds, rel, num, worst, rts):
        print(f"roundtrip seed {s}: 1d held-out relative RMS {r:.4f} (Cycles node tree; numpy relight "
              f"{n:.4f}), worst shot {w:.3f}, tabular {rt['levels']['tabular']['relative']:.4f}, "
              f"Lambert {rt['lambert_baseline']['relative']:.4f}, separation {rt['separation']['mean']:.3f}")
    print(f"roundtrip 1d: median of {len(rel)} seeds {np.median(rel):.4f} (mean {np.mean(rel):.4f}); "
          f"worst shot over the seeds {max(worst):.3f}")

    good, cases = auto_k()
    print(f"terms auto: true K in {good} of {cases} captures (bench_terms.py --no-old)")
    summary = {"code_key": RESULTS.name, "aniso": aniso, "roundtrip_1d": rel, "worst_shot": worst,
               "auto_k": [good, cases], "seconds": round(time.perf_counter() - t0, 1)}
    from ist_addon.atomic import write_json
    write_json(RESULTS / "bench_fidelity.json", summary)
    print(f"figures: {RESULTS / 'bench_fidelity.json'} ({summary['seconds']:.0f} s)")
    print(f"bench-fidelity: aniso_sep={aniso['anisotropic']['separation']:.3f} "
          f"roundtrip_1d={np.median(rel):.3f} worst_shot={max(worst):.3f} auto_k={good}/{cases}")


if __name__ == "__main__":
    main()
