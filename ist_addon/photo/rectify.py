"""A raw capture to a rectified ist-capture v1 (issue 14, item 5; formats in
docs/capture-format.md, "Raw captures" and "ist-capture v1").

For every entry of the raw capture: decode and merge its photo or bracket into linear
radiance (decode.py), detect the target and solve the camera pose (register.py),
resample onto the W x H texel grid of the target's window (resample.py). The entry's
view becomes {"position": camera centre, metres, sample frame}, so per-texel view
directions are exact (near field); its light and light_intensity are the raw
manifest's.

Images are written as 32-bit unsigned TIFF, codes = value * exposure * (2^32 - 1) with
the entry's `exposure` chosen so the brightest texel is just below the top code: the
pixel model of v1 gives back the value to 3e-8 relative, and an unobserved texel
(confidence 0: clipped in every photo of the bracket, or outside the photo) is written
at the top code, which `decompose` reads as saturated (confidence 0). The fractional
per-texel confidence is written beside it, `confidence/NNNN.exr`, and named by the
entry's "confidence" key (ignored by decompose).
"""

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import replace_folder, write_file, write_json
from ..errors import ISTError, path_name, warn
from ..imageio import oiio_module, write_exr
from . import aruco
from .camera import load_camera
from .decode import merge
from .raw_capture import load_raw_capture
from .register import MAX_RMS_PX, RegistrationError, detection_image, detector, register
from .resample import resample
from .target import load_target

TOP = 4294967295            # uint32 code read as saturated
FULL = TOP - 1


@dataclass
class Result:
    entries: list = field(default_factory=list)     # manifest entries written
    skipped: list = field(default_factory=list)     # (entry index, message)
    rms_px: list = field(default_factory=list)      # per written entry
    poses: list = field(default_factory=list)
    width: int = 0
    height: int = 0
    size_m: tuple = ()
    sub: list = field(default_factory=list)
    seconds: float = 0.0


def write_uint32(path, rgb, conf):
    """The texels as uint32 TIFF (see the module doc); returns the entry's exposure."""
    oiio = oiio_module()
    seen = conf > 0
    top = float(rgb[seen].max()) if seen.any() else 0.0
    scale = FULL / top if top > 0 else 1.0
    codes = np.rint(np.clip(rgb.astype(np.float64) * scale, 0, FULL)).astype(np.uint32)
    codes[~seen] = TOP
    h, w = codes.shape[:2]

    def write(tmp):
        out = oiio.ImageOutput.create(tmp)
        spec = oiio.ImageSpec(w, h, 3, "uint")
        spec.attribute("compression", "zip")
        if out is None or not out.open(tmp, spec) or not out.write_image(codes) or not out.close():
            raise ISTError(f"{path_name(path)}: cannot write the TIFF "
                           f"({oiio.geterror() if out is None else out.geterror()})")
    write_file(path, write)
    return scale / TOP            # pixel = code / TOP / exposure = rgb


def grid_size(texels, size_m):
    W = int(texels)
    if W < 1:
        raise ISTError(f"--texels: must be >= 1, got {texels}")
    return W, max(1, int(round(W * size_m[1] / size_m[0])))


def rectify(raw_path, out, texels=64, camera_path=None, skip_bad=False, force=False,
            max_rms_px=MAX_RMS_PX, progress=None, target_path=None):
    """Rectify the raw capture at `raw_path` into the folder `out`; returns a Result.
    camera_path, target_path: files used instead of the manifest's "camera", "target"."""
    t0 = time.monotonic()
    raw = load_raw_capture(raw_path)
    target_file = target_path if target_path is not None else raw.target
    if target_file is None:
        raise ISTError(f"{path_name(raw.manifest)}: names no target file; pass --target "
                       f"target.json (the file `python -m ist_addon target` wrote with the print)")
    cam_file = camera_path if camera_path is not None else raw.camera
    if cam_file is None:
        raise ISTError(f"{path_name(raw.manifest)}: names no camera file; pass --camera camera.json")
    camera = load_camera(cam_file)
    target = load_target(target_file)
    size_m = (target.sample_mm[0] / 1000.0, target.sample_mm[1] / 1000.0)
    W, H = grid_size(texels, size_m)
    det = detector(target.dictionary)
    res = Result(width=W, height=H, size_m=size_m)
    n = len(raw.entries)
    report = progress if progress is not None else (lambda *a, **k: None)
    aruco.cv2()

    def build(tmp):
        (tmp / "images").mkdir()
        (tmp / "confidence").mkdir()
        for k, e in enumerate(raw.entries):
            label = path_name(e.photos[0].path.relative_to(raw.root))
            report("rectify", k / n, f"entry {k + 1}/{n}: {label}")
            rgb, trust = merge(e.photos, raw.white_balance)
            rows, cols = rgb.shape[:2]
            if (cols, rows) != tuple(camera.size):
                raise ISTError(f"{label}: photo is {cols}x{rows} but the camera file "
                               f"{path_name(cam_file)} was calibrated at "
                               f"{camera.size[0]}x{camera.size[1]}")
            try:
                pose = register(detection_image(rgb), target, camera, label, det, max_rms_px)
            except RegistrationError as exc:
                if not skip_bad:
                    raise ISTError(f"{exc} (entry {e.index}; --skip-bad leaves such photos out)") from None
                res.skipped.append((e.index, str(exc)))
                continue
            tex, conf, sub = resample(rgb, trust, pose, camera, W, H, size_m)
            i = len(res.entries)
            rel = f"images/{i:04d}.tif"
            exposure = write_uint32(tmp / rel, tex, conf)
            write_exr(tmp / "confidence" / f"{i:04d}.exr", conf)
            entry = {"file": rel, "exposure": exposure,
                     "light": e.light, "light_intensity": list(e.light_intensity),
                     "view": {"position": [round(float(v), 7) for v in pose.centre]},
                     "confidence": f"confidence/{i:04d}.exr",
                     "rectify": {"raw_entry": e.index, "markers": pose.markers,
                                 "reprojection_rms_px": round(pose.rms_px, 4),
                                 "rvec": pose.rvec.tolist(), "tvec_m": pose.tvec.tolist(),
                                 "sub_samples": sub}}
            if e.shot is not None:
                entry["shot"] = e.shot
            res.entries.append(entry)
            res.rms_px.append(pose.rms_px)
            res.poses.append(pose)
            res.sub.append(sub)
        if not res.entries:
            raise ISTError(f"{path_name(raw.manifest)}: no photo could be registered "
                           f"({len(res.skipped)} skipped)")
        manifest = {"format": "ist-capture", "version": 1,
                    "name": raw.name or raw.root.name, "rectified": True,
                    "color_space": "linear", "size_m": list(size_m),
                    "generator": {"tool": "ist rectify", "raw_capture": str(raw.manifest),
                                  "camera": str(Path(cam_file).resolve()),
                                  "target": str(Path(target_file).resolve()), "texels": [W, H],
                                  "skipped": [{"entry": i, "problem": m} for i, m in res.skipped]},
                    "images": res.entries}
        write_json(tmp / "capture.json", manifest)
        report("rectify", 1.0, f"{len(res.entries)} entries")

    replace_folder(Path(out), build, force=force)
    if res.skipped:
        warn(f"{len(res.skipped)} photo(s) left out (--skip-bad): "
             + "; ".join(m for _, m in res.skipped[:12]))
    res.seconds = time.monotonic() - t0
    return res


def summary(res, out):
    rms = np.asarray(res.rms_px)
    return (f"wrote {out}: {len(res.entries)} entries, {res.width}x{res.height} texels over "
            f"{res.size_m[0] * 1000:g} x {res.size_m[1] * 1000:g} mm, marker reprojection RMS "
            f"mean {rms.mean():.3f} px, worst {rms.max():.3f} px, {res.seconds:.1f} s"
            + (f"; {len(res.skipped)} left out" if res.skipped else ""))

