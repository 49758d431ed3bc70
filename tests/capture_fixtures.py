"""Small real captures on disk for the tests, written with OpenImageIO / OpenEXR directly
(not through ist_addon, so a bug there cannot hide in both writer and reader)."""

import json
import os
from pathlib import Path

import numpy as np
import OpenEXR
import OpenImageIO as oiio

W, H = 8, 6


def write_oiio(path, array, fmt=None, channelnames=None):
    """Write an array with OIIO; fmt defaults from the dtype ('uint8', 'uint16', 'float')."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    a = np.asarray(array)
    if a.ndim == 2:
        a = a[..., None]
    if fmt is None:
        fmt = {np.dtype(np.uint8): "uint8", np.dtype(np.uint16): "uint16"}.get(a.dtype, "float")
        if fmt == "float":
            a = a.astype(np.float32)
    h, w, c = a.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    if channelnames:
        spec.channelnames = tuple(channelnames)
    if c in (2, 4):
        spec.alpha_channel = c - 1
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(np.ascontiguousarray(a)), out.geterror()
    out.close()
    return path


def write_exr_raw(path, array):
    """Float32 EXR via the OpenEXR module (RGB or single channel 'Y')."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    a = np.asarray(array, dtype=np.float32)
    ch = {"RGB": a} if a.ndim == 3 else {"Y": a}
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(hdr, ch) as f:
        f.write(str(path))
    return path


def ramp(h=H, w=W, scale=1.0, offset=0.05):
    """A distinct positive value per texel and channel."""
    r, c = np.mgrid[0:h, 0:w]
    base = offset + (r * w + c) / float(h * w)
    return (np.stack([base, 0.5 * base, 0.25 * base + 0.1], axis=2) * scale).astype(np.float32)


def default_entries(n=3, ext="exr"):
    """n distant lights at various zeniths, camera overhead."""
    out = []
    for i in range(n):
        th = np.radians(10 + 20 * i)
        ph = np.radians(70 * i)
        d = [float(np.sin(th) * np.cos(ph)), float(np.sin(th) * np.sin(ph)), float(np.cos(th))]
        out.append({"file": f"images/{i:04d}.{ext}", "light": {"direction": d},
                    "light_intensity": [1.0, 1.0, 1.0], "view": {"direction": [0.0, 0.0, 1.0]}})
    return out


def write_capture(folder, entries=None, images=None, manifest_extra=None, write_images=True,
                  size=(W, H), raw_manifest=None):
    """Write capture.json (+ EXR images unless given) into folder; return the folder.

    images: {relative file: array} to write instead of the default ramps.
    manifest_extra: keys to merge into (or, with value None, drop from) the manifest.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    entries = default_entries() if entries is None else entries
    doc = {"format": "ist-capture", "version": 1, "name": "test", "rectified": True,
           "size_m": [0.08, 0.06], "color_space": "linear", "images": entries}
    for k, v in (manifest_extra or {}).items():
        if v is None:
            doc.pop(k, None)
        else:
            doc[k] = v
    if raw_manifest is not None:
        (folder / "capture.json").write_text(raw_manifest)
    else:
        (folder / "capture.json").write_text(json.dumps(doc, indent=1))
    if images is not None:
        for rel, arr in images.items():
            write_any(folder / rel, arr)
    elif write_images:
        for i, e in enumerate(entries):
            if isinstance(e, dict) and isinstance(e.get("file"), str):
                target = (folder / e["file"])
                if target.resolve().is_relative_to(folder.resolve()):
                    write_any(target, ramp(size[1], size[0], scale=1.0 + i))
    return folder


def write_any(path, arr):
    path = Path(path)
    if path.suffix.lower() == ".exr" and np.asarray(arr).dtype.kind == "f":
        return write_exr_raw(path, arr)
    return write_oiio(path, arr)


def write_diligent(folder, n=4, size=(W, H), with_mask=True, with_gt=True, intensities=None):
    """A tiny DiLiGenT-style folder: 16-bit PNGs, filenames/light_directions/light_intensities."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    w, h = size
    names, dirs = [], []
    for i in range(n):
        name = f"{i + 1:03d}.png"
        img = (ramp(h, w, scale=0.5) * 65535).astype(np.uint16)
        img[0, 0, :] = 65535        # one saturated texel per image
        write_oiio(folder / name, img)
        names.append(name)
        th, ph = np.radians(15 + 5 * i), np.radians(90 * i)
        dirs.append([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    ints = intensities if intensities is not None else [[1.0 + i, 2.0, 3.0] for i in range(n)]
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    (folder / "light_directions.txt").write_text("\n".join(" ".join(f"{x:.6f}" for x in d) for d in dirs) + "\n")
    (folder / "light_intensities.txt").write_text("\n".join(" ".join(f"{x:.4f}" for x in v) for v in ints) + "\n")
    if with_mask:
        m = np.zeros((h, w, 3), np.uint8)
        m[1:-1, 1:-1] = 255
        write_oiio(folder / "mask.png", m)
    if with_gt:
        (folder / "Normal_gt.mat").write_bytes(b"MATLAB 5.0 MAT-file placeholder for path tests")
    return folder


def write_diligent_sphere(folder, H=36, Wd=44, M=48, seed=0, alpha=0.12):
    """A DiLiGenT-layout folder: a Ward + Lambert sphere, 16-bit PNGs with a saturated
    highlight, per-image RGB intensities, mask.png, Normal_gt.mat and a perturbed
    'published' Normal_L2. Returns (true normals, pixel / E, mask indices, Normal_L2)."""
    import scipy.io
    from ist_addon.normals import ward as W
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    r, c = np.mgrid[0:H, 0:Wd]
    R = 0.45 * H
    x, y = (c + 0.5 - Wd / 2) / R, (H / 2 - r - 0.5) / R        # y up, row 0 at the top
    inside = x * x + y * y < 0.92
    n = np.zeros((H, Wd, 3))
    n[..., 0], n[..., 1] = np.where(inside, x, 0), np.where(inside, y, 0)
    n[..., 2] = np.where(inside, np.sqrt(np.clip(1 - x * x - y * y, 0, 1)), 0)
    th = np.radians(rng.uniform(5, 45, M))
    ph = rng.uniform(0, 2 * np.pi, M)
    L = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    E = rng.uniform(0.6, 1.4, (M, 3))
    idx = np.nonzero(inside.reshape(-1))[0]
    B = W.frames_from(n.reshape(-1, 3)[idx])
    wi_l = W.local(B, L)
    wo_l = W.local(B, np.tile([0.0, 0.0, 1.0], (M, 1)))
    f = W.ward_brdf(wi_l, wo_l, np.array([0.6, 0.5, 0.4]), np.array([0.3, 0.3, 0.3]), alpha, alpha)
    rad = f * np.maximum(wi_l[..., 2], 0)[..., None]           # (N, M, 3) = pixel / E
    scale = 1.6
    names = []
    for j in range(M):
        img = np.zeros((H * Wd, 3))
        img[idx] = rad[:, j] * E[j] / scale
        code = np.clip(np.round(img * 65535), 0, 65535).astype(np.uint16)
        names.append(f"{j + 1:03d}.png")
        write_oiio(folder / names[-1], code.reshape(H, Wd, 3))
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    np.savetxt(folder / "light_directions.txt", L, fmt="%.6f")
    np.savetxt(folder / "light_intensities.txt", E / scale, fmt="%.8f")
    write_oiio(folder / "mask.png", (inside * 255).astype(np.uint8))
    scipy.io.savemat(folder / "Normal_gt.mat", {"Normal_gt": n})
    tilt = np.radians(2.0)             # a known error: 2 degrees about x
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    l2 = n @ Rx.T
    scipy.io.savemat(folder / "baseline_lambertian_Normal_l2.mat", {"Normal_L2": l2})
    return n, rad, idx, l2


def listing(folder):
    """Every file under folder with size and mtime: to prove nothing was written."""
    folder = Path(folder)
    return sorted((str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns)
                  for p in folder.rglob("*"))


def repo_root():
    return Path(__file__).resolve().parents[1]


def run_inspect(*args):
    """`python -m ist_addon inspect ...` as a subprocess; returns CompletedProcess."""
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=str(repo_root()))
    return subprocess.run([sys.executable, "-m", "ist_addon", "inspect", *map(str, args)],
                          capture_output=True, text=True, cwd=str(repo_root()), env=env, timeout=120)
