"""Reading captures from disk: ist-capture v1 (capture.json), DiLiGenT folders, RTI .lp files.

`load_capture` parses and validates the whole manifest and every image header before
any pixel is read (CAPTURE_FORMAT.md, "Errors"); `read_image` then reads one image at a
time. Nothing here writes to disk.
"""

import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from .errors import CaptureError, entry_label
from .imageio import ImageReadError, check_linear, read_header, read_pixels, srgb_to_linear
from .model import Capture, Emitter, Entry

MANIFEST = "capture.json"
FORMAT = "ist-capture"
VERSION = 1
COLOR_SPACES = ("linear", "srgb")
DILIGENT_FILES = ("filenames.txt", "light_directions.txt")


# ---------------------------------------------------------------- entry point

def load_capture(path, *, color_space=None, require_images=True):
    """Read and validate a capture; return a `Capture` (no pixels read except the mask).

    path: a capture folder, its capture.json, a DiLiGenT folder, or an RTI .lp file.
    color_space: override for layouts that do not say ('linear' by default for
    DiLiGenT and .lp); for ist-capture it must agree with the manifest if given.
    require_images=False (ist-capture only) accepts a manifest whose images do not
    exist yet, e.g. a list of directions to relight: the size then comes from the
    images that exist, or is 0 x 0 when none does.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise CaptureError(p, "capture not found (no such file or folder)")
    p = Path(os.path.abspath(p))
    if color_space is not None and color_space not in COLOR_SPACES:
        raise CaptureError(p, f"unknown color_space {color_space!r} (expected 'linear' or 'srgb')")
    if p.is_dir():
        if (p / MANIFEST).is_file():
            return _load_ist(p / MANIFEST, color_space, require_images)
        if all((p / f).is_file() for f in DILIGENT_FILES):
            return _load_diligent(p, color_space)
        lps = sorted(p.glob("*.lp"))
        if len(lps) == 1:
            return _load_lp(lps[0], color_space)
        raise CaptureError(p, f"not a capture folder: no {MANIFEST}, no DiLiGenT "
                              "filenames.txt + light_directions.txt, and not exactly one .lp file")
    if p.suffix.lower() == ".lp":
        return _load_lp(p, color_space)
    if p.suffix.lower() == ".json":
        return _load_ist(p, color_space, require_images)
    if p.name in DILIGENT_FILES and all((p.parent / f).is_file() for f in DILIGENT_FILES):
        return _load_diligent(p.parent, color_space)
    raise CaptureError(p, "unknown capture file type (expected a folder, capture.json or .lp)")


# ---------------------------------------------------------------- small validators

def _show(value):
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite_vec(value, n=3):
    """A list of n finite numbers as float64, or None."""
    if not isinstance(value, (list, tuple)) or len(value) != n or not all(_is_number(x) for x in value):
        return None
    a = np.array(value, dtype=np.float64)
    return a if np.all(np.isfinite(a)) else None


def _direction(value):
    """Unit vector, or None when value is not a finite non-zero 3-vector."""
    a = _finite_vec(value)
    if a is None:
        return None
    n = float(np.linalg.norm(a))
    return a / n if n > 1e-12 and math.isfinite(n) else None


def _inside(root, rel):
    """Resolved absolute path of rel under root, or None when it escapes root."""
    target = (root / rel).resolve()
    return target if target.is_relative_to(root.resolve()) else None


def _corner_positions(size_m):
    sx, sy = size_m if size_m is not None else (1.0, 1.0)
    return np.array([[sx * a / 2, sy * b / 2, 0.0] for a in (-1, 1) for b in (-1, 1)])


def _check_above(emitter, size_m, file, label, what):
    """Refuse an emitter below (or in) the sample plane for every texel."""
    if emitter.kind == "distant":
        if emitter.vec[2] <= 0:
            raise CaptureError(file, f"{what} direction {_fmt(emitter.vec)} points below the sample "
                                     "plane (z <= 0) for every texel", label)
        return
    # Point emitter: the cosine at a plane texel has the sign of z for every texel;
    # checking the four corners covers the whole (convex) region.
    d = emitter.vec[None, :] - _corner_positions(size_m)
    cos = d[:, 2] / np.linalg.norm(d, axis=1).clip(1e-300)
    if np.all(cos <= 0):
        raise CaptureError(file, f"{what} position {_fmt(emitter.vec)} m is below the sample plane "
                                 "(z <= 0) for every texel", label)


def _fmt(v):
    return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"


def _emitter(obj, file, label, what):
    """Parse {"direction": [...]} or {"position": [...]} into an Emitter."""
    if not isinstance(obj, dict):
        raise CaptureError(file, f"'{what}' must be an object with 'direction' or 'position', "
                                 f"got {_show(obj)}", label)
    keys = [k for k in ("direction", "position") if k in obj]
    if len(keys) != 1:
        raise CaptureError(file, f"'{what}' must have exactly one of 'direction' or 'position', "
                                 f"got keys {sorted(obj)}", label)
    if keys[0] == "direction":
        vec = _direction(obj["direction"])
        if vec is None:
            raise CaptureError(file, f"{what} direction {_show(obj['direction'])} is not a finite "
                                     "non-zero 3-vector", label)
        return Emitter("distant", vec)
    vec = _finite_vec(obj["position"])
    if vec is None:
        raise CaptureError(file, f"{what} position {_show(obj['position'])} is not 3 finite "
                                 "numbers (meters)", label)
    return Emitter("point", vec)


def _intensity(value, file, label, what="light_intensity"):
    if _is_number(value):
        value = [value] * 3
    a = _finite_vec(value)
    if a is None or np.any(a < 0) or not np.any(a > 0):
        raise CaptureError(file, f"{what} {_show(value)} must be 3 finite numbers >= 0, not all 0 "
                                 "(RGB)", label)
    return a


def _image_headers(capture_file, entries):
    """Open every image header; all must be readable and share one size. Returns (W, H)."""
    size = None
    first = None
    for e in entries:
        try:
            h = read_header(e.file)
        except ImageReadError as exc:
            raise CaptureError(e.file, exc.problem, e.label) from None
        if size is None:
            size, first = (h.width, h.height), e
        elif (h.width, h.height) != size:
            raise CaptureError(e.file, f"image is {h.width}x{h.height} but {first.label} is "
                                       f"{size[0]}x{size[1]}: all images must have the same size",
                               e.label)
    return size


def _read_mask(mask_file, size):
    """(H, W) bool, True where any colour channel is non-zero."""
    try:
        h = read_header(mask_file)
        if (h.width, h.height) != size:
            raise CaptureError(mask_file, f"mask is {h.width}x{h.height} but the images are "
                                          f"{size[0]}x{size[1]}", "mask")
        img = read_pixels(mask_file, expect_size=size)
        if not img.header.is_integer:
            check_linear(mask_file, img.rgb)
    except ImageReadError as exc:
        raise CaptureError(mask_file, exc.problem, "mask") from None
    return np.any(img.rgb > 0, axis=2)


# ---------------------------------------------------------------- ist-capture v1

def _load_ist(manifest, color_space_override, require_images=True):
    root = manifest.parent
    if not manifest.is_file():
        raise CaptureError(manifest, "manifest not found")
    try:
        text = manifest.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CaptureError(manifest, f"manifest is not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise CaptureError(manifest, f"cannot read manifest ({exc.strerror})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CaptureError(manifest, f"manifest is not valid JSON: {exc.msg} at line {exc.lineno}, "
                                     f"column {exc.colno}") from None
    if not isinstance(doc, dict):
        raise CaptureError(manifest, f"manifest must be a JSON object, got {type(doc).__name__}")

    fmt = doc.get("format", None)
    if fmt != FORMAT:
        found = "missing" if "format" not in doc else f"{_show(fmt)}"
        raise CaptureError(manifest, f"unknown format {found} (expected \"{FORMAT}\")")
    ver = doc.get("version", None)
    if not (type(ver) is int and ver == VERSION):
        found = "missing" if "version" not in doc else _show(ver)
        raise CaptureError(manifest, f"unsupported version {found} (expected {VERSION})")
    if doc.get("rectified", None) is not True:
        found = "missing" if "rectified" not in doc else _show(doc["rectified"])
        raise CaptureError(manifest, f"'rectified' must be true in version 1, found {found}")

    cs = doc.get("color_space", "linear")
    if cs not in COLOR_SPACES:
        raise CaptureError(manifest, f"unknown color_space {_show(cs)} (expected \"linear\" or \"srgb\")")
    if color_space_override is not None and color_space_override != cs:
        raise CaptureError(manifest, f"color_space {_show(cs)} in the manifest disagrees with the "
                                     f"requested {color_space_override!r}")

    size_m = None
    if "size_m" in doc:
        a = _finite_vec(doc["size_m"], 2)
        if a is None or np.any(a <= 0):
            raise CaptureError(manifest, f"size_m {_show(doc['size_m'])} must be 2 finite positive "
                                         "numbers (width, height in meters)")
        size_m = (float(a[0]), float(a[1]))

    name = doc.get("name", "")
    if not isinstance(name, str):
        raise CaptureError(manifest, f"'name' must be text, got {_show(name)}")

    images = doc.get("images", None)
    if images is None:
        raise CaptureError(manifest, "no 'images' list: a capture needs at least one image")
    if not isinstance(images, list):
        raise CaptureError(manifest, f"'images' must be a list, got {type(images).__name__}")
    if not images:
        raise CaptureError(manifest, "'images' is empty: a capture needs at least one image")

    entries = []
    for i, item in enumerate(images):
        if not isinstance(item, dict):
            raise CaptureError(manifest, f"image entry must be an object, got {_show(item)}",
                               f"entry {i}")
        rel = item.get("file", None)
        if not isinstance(rel, str) or not rel.strip():
            raise CaptureError(manifest, f"'file' must be a non-empty path, got {_show(rel)}",
                               f"entry {i}")
        label = entry_label(i, rel)
        file = _inside(root, rel)
        if file is None:
            raise CaptureError(manifest, f"path {rel!r} escapes the capture folder {root}", label)
        for k in ("light", "view"):
            if k not in item:
                raise CaptureError(manifest, f"missing '{k}'", label)
        light = _emitter(item["light"], manifest, label, "light")
        view = _emitter(item["view"], manifest, label, "view")
        intensity = _intensity(item.get("light_intensity", [1.0, 1.0, 1.0]), manifest, label)
        exposure = item.get("exposure", 1.0)
        if not _is_number(exposure) or not math.isfinite(exposure) or exposure <= 0:
            raise CaptureError(manifest, f"exposure {_show(exposure)} must be a finite positive number",
                               label)
        for em, what in ((light, "light"), (view, "view")):
            if em.kind == "point" and size_m is None:
                raise CaptureError(manifest, f"size_m is missing but the {what} is given as a "
                                             "position: size_m is required to place the texels", label)
        _check_above(light, size_m, manifest, label, "light")
        _check_above(view, size_m, manifest, label, "view (camera)")
        entries.append(Entry(index=i, name=rel, file=file, light=light, view=view,
                             intensity=intensity, exposure=float(exposure)))

    mask_file = None
    if "mask" in doc:
        m = doc["mask"]
        if not isinstance(m, str) or not m.strip():
            raise CaptureError(manifest, f"'mask' must be a path, got {_show(m)}")
        mask_file = _inside(root, m)
        if mask_file is None:
            raise CaptureError(manifest, f"mask path {m!r} escapes the capture folder {root}")

    present = entries if require_images else [e for e in entries if e.file.is_file()]
    width, height = _image_headers(manifest, present) if present else (0, 0)
    extras = {}
    if mask_file is not None and width:
        mask = _read_mask(mask_file, (width, height))
        extras["mask"] = mask_file
    else:
        mask = np.ones((height, width), dtype=bool)
    return Capture(path=manifest, root=root, layout="ist-capture", width=width, height=height,
                   entries=entries, mask=mask, color_space=cs, size_m=size_m, name=name,
                   planar=True, extras=extras)


# ---------------------------------------------------------------- DiLiGenT

def _text_lines(file):
    """[(line number, stripped text)] of the non-empty lines of a text file."""
    try:
        text = file.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise CaptureError(file, "not UTF-8 text") from None
    except OSError as exc:
        raise CaptureError(file, f"cannot read ({exc.strerror})") from None
    return [(n, ln.strip()) for n, ln in enumerate(text.splitlines(), 1) if ln.strip()]


def _number_rows(file, ncols):
    rows = []
    for n, ln in _text_lines(file):
        parts = ln.replace(",", " ").split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            vals = None
        if vals is None or len(vals) != ncols:
            raise CaptureError(file, f"line {n}: expected {ncols} numbers, got {ln!r}")
        rows.append((n, vals))
    return rows


def _load_diligent(folder, color_space):
    names_file = folder / "filenames.txt"
    dirs_file = folder / "light_directions.txt"
    ints_file = folder / "light_intensities.txt"
    names = _text_lines(names_file)
    if not names:
        raise CaptureError(names_file, "lists no images: a capture needs at least one image")
    dirs = _number_rows(dirs_file, 3)
    if len(dirs) != len(names):
        raise CaptureError(dirs_file, f"has {len(dirs)} light directions but filenames.txt lists "
                                      f"{len(names)} images")
    if ints_file.is_file():
        ints = _number_rows(ints_file, 3)
        if len(ints) != len(names):
            raise CaptureError(ints_file, f"has {len(ints)} intensities but filenames.txt lists "
                                          f"{len(names)} images")
    else:
        raise CaptureError(ints_file, "light_intensities.txt is missing (DiLiGenT needs one RGB "
                                      "intensity per image)")
    view = Emitter("distant", np.array([0.0, 0.0, 1.0]))
    entries = []
    for i, ((_, rel), (ln_d, d), (ln_i, inten)) in enumerate(zip(names, dirs, ints)):
        label = entry_label(i, rel)
        file = _inside(folder, rel)
        if file is None:
            raise CaptureError(names_file, f"path {rel!r} escapes the capture folder {folder}", label)
        vec = _direction(d)
        if vec is None:
            raise CaptureError(dirs_file, f"line {ln_d}: light direction {_fmt(d)} is not a finite "
                                          "non-zero vector", label)
        light = Emitter("distant", vec)
        _check_above(light, None, dirs_file, label, "light")
        intensity = _intensity(inten, ints_file, label, f"line {ln_i}: light intensity")
        entries.append(Entry(index=i, name=rel, file=file, light=light, view=view,
                             intensity=intensity, exposure=1.0))
    width, height = _image_headers(names_file, entries)
    extras = {}
    mask_file = folder / "mask.png"
    if mask_file.is_file():
        mask = _read_mask(mask_file, (width, height))
        extras["mask"] = mask_file
    else:
        mask = np.ones((height, width), dtype=bool)
    gt = folder / "Normal_gt.mat"
    if gt.is_file():
        extras["normals_gt"] = gt
    return Capture(path=folder, root=folder, layout="diligent", width=width, height=height,
                   entries=entries, mask=mask, color_space=color_space or "linear", size_m=None,
                   name=folder.name, planar=False, extras=extras)


# ---------------------------------------------------------------- RTI .lp

def _load_lp(lp, color_space):
    root = lp.parent
    lines = _text_lines(lp)
    if not lines:
        raise CaptureError(lp, "file is empty: expected the image count on the first line")
    n0, first = lines[0]
    try:
        count = int(first.split()[0])
    except ValueError:
        raise CaptureError(lp, f"line {n0}: expected the image count, got {first!r}") from None
    if count <= 0:
        raise CaptureError(lp, f"image count is {count}: a capture needs at least one image")
    rows = lines[1:]
    if len(rows) != count:
        raise CaptureError(lp, f"the first line announces {count} images but {len(rows)} follow")
    view = Emitter("distant", np.array([0.0, 0.0, 1.0]))
    one = np.ones(3)
    entries = []
    for i, (n, ln) in enumerate(rows):
        parts = ln.split()
        try:
            vals = [float(x) for x in parts[-3:]]
        except ValueError:
            vals = None
        if len(parts) < 4 or vals is None:
            raise CaptureError(lp, f"line {n}: expected 'filename lx ly lz', got {ln!r}", f"entry {i}")
        rel = ln.rsplit(None, 3)[0]
        label = entry_label(i, rel)
        file = _lp_image(root, rel)
        if file is None:
            raise CaptureError(lp, f"path {rel!r} escapes the capture folder {root}", label)
        vec = _direction(vals)
        if vec is None:
            raise CaptureError(lp, f"line {n}: light direction {_fmt(vals)} is not a finite "
                                   "non-zero vector", label)
        light = Emitter("distant", vec)
        _check_above(light, None, lp, label, "light")
        entries.append(Entry(index=i, name=rel, file=file, light=light, view=view,
                             intensity=one.copy(), exposure=1.0))
    width, height = _image_headers(lp, entries)
    mask = np.ones((height, width), dtype=bool)
    return Capture(path=lp, root=root, layout="rti-lp", width=width, height=height,
                   entries=entries, mask=mask, color_space=color_space or "linear", size_m=None,
                   name=lp.stem, planar=True, extras={})


def _lp_image(root, rel):
    """Relative names must stay inside the folder. Absolute names (often written by the
    capture machine, e.g. C:\\rti\\img_01.jpg) fall back to the file name beside the .lp."""
    norm = rel.replace("\\", "/")
    drive = len(norm) > 1 and norm[1] == ":"
    if norm.startswith("/") or drive:
        if not drive:
            p = Path(norm).resolve()
            if p.is_relative_to(root.resolve()):
                return p
        return _inside(root, norm.rsplit("/", 1)[-1])
    return _inside(root, norm)


# ---------------------------------------------------------------- pixels

def read_image(capture, entry):
    """(rgb, valid) of one entry: rgb float32 (H,W,3) linear radiance after colour decoding
    and division by exposure (not by light intensity); valid bool (H,W,3), False where an
    integer channel is saturated (read-only; shared between float images)."""
    try:
        img = read_pixels(entry.file, expect_size=(capture.width, capture.height))
        if not img.header.is_integer and not img.linear_ok:
            check_linear(entry.file, img.rgb)            # raises, with the counts
    except ImageReadError as exc:
        raise CaptureError(entry.file, exc.problem, entry.label) from None
    rgb = img.rgb                                        # a fresh array: ours to modify
    if capture.color_space == "srgb":
        rgb = srgb_to_linear(rgb)
    if entry.exposure != 1.0:
        np.divide(rgb, np.float32(entry.exposure), out=rgb)
    return rgb.astype(np.float32, copy=False), img.valid


def manifest_files(capture):
    """The text files that define a capture (for hashing and provenance)."""
    if capture.layout == "diligent":
        files = [capture.root / f for f in ("filenames.txt", "light_directions.txt",
                                            "light_intensities.txt")]
    else:
        files = [capture.path]
    if "mask" in capture.extras:
        files.append(Path(capture.extras["mask"]))
    return [f for f in files if f.is_file()]


def capture_hash(capture, contents=False):
    """sha256 hex digest: manifest bytes + each image's name and size and mtime (or, with
    contents=True, the image bytes; slower but stable across copies)."""
    h = hashlib.sha256()
    h.update(f"{capture.layout}\0".encode())
    for f in manifest_files(capture):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    for e in capture.entries:
        h.update(e.name.encode() + b"\0")
        if contents:
            with open(e.file, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
        else:
            st = os.stat(e.file)
            h.update(f"{st.st_size}:{st.st_mtime_ns}\0".encode())
    return h.hexdigest()
