"""Reading captures from disk: ist-capture v1 (capture.json), DiLiGenT folders, RTI .lp files.

`load_capture` parses and validates the whole manifest and every image header before
any pixel is read (docs/capture-format.md, "Errors"); `read_image` then reads one image at a
time. Nothing here writes to disk.
"""

import hashlib
import json
import math
import os
import shlex
from pathlib import Path
from typing import Optional

import numpy as np

from . import budget
from .errors import CaptureError, entry_label, quote, warn
from .hints import PathArg
from .imageio import ImageReadError, check_linear, read_header, read_pixels, srgb_to_linear
from .model import Capture, Emitter, Entry
from .paths import PathProblem, inside, kind, reason

MANIFEST = "capture.json"
FORMAT = "ist-capture"
VERSION = 1
COLOR_SPACES = ("linear", "srgb")
DILIGENT_FILES = ("filenames.txt", "light_directions.txt")
MAX_MANIFEST_BYTES = 64 << 20     # ~250,000 entries; a larger "manifest" is not one
MAX_INT_DIGITS = 100              # longer integers are read as floats (inf past 1e308)
# Values float32 pixels and trees keep: exposure and light intensity (whose product
# divides a pixel, up to 65504 in half float) in [1e-12, 1e12], sizes in meters and
# point positions up to 1e6 m. 1e-320 is 0 and 1e308 is inf in float32.
SCALE_RANGE = (1e-12, 1e12)
SIZE_M_RANGE = (1e-6, 1e6)
MAX_POSITION_M = 1e6
GRAZING_Z = 0.02                  # cos(88.9 deg): accepted with a warning below this


# ---------------------------------------------------------------- entry point

def load_capture(path: PathArg, *, color_space: Optional[str] = None,
                 require_images: bool = True) -> Capture:
    """Read and validate a capture; return a `Capture` (no pixels read except the mask).

    path: a capture folder, its capture.json, a DiLiGenT folder, or an RTI .lp file.
    color_space: override for layouts that do not say ('linear' by default for
    DiLiGenT and .lp); for ist-capture it must agree with the manifest if given.
    require_images=False (ist-capture only) accepts a manifest whose images do not
    exist yet, e.g. a list of directions to relight: the size then comes from the
    images that exist, or is 0 x 0 when none does.
    """
    p = Path(path).expanduser()
    if _kind(p) == "missing":
        raise CaptureError(p, "capture not found (no such file or folder)")
    p = Path(os.path.abspath(p))
    if color_space is not None and color_space not in COLOR_SPACES:
        raise CaptureError(p, f"unknown color_space {quote(color_space)} (expected 'linear' or 'srgb')")
    if _kind(p) == "dir":
        if not os.access(p, os.R_OK | os.X_OK):
            raise CaptureError(p, "cannot open the capture folder (permission denied)")
        if _kind(p / MANIFEST) == "file":
            return _load_ist(p / MANIFEST, color_space, require_images)
        if all(_kind(p / f) == "file" for f in DILIGENT_FILES):
            return _load_diligent(p, color_space)
        try:
            lps = sorted(p.glob("*.lp"))
        except OSError as exc:
            raise CaptureError(p, f"cannot list the capture folder ({exc.strerror})") from None
        if len(lps) == 1:
            return _load_lp(lps[0], color_space)
        raise CaptureError(p, f"not a capture folder: no {MANIFEST}, no DiLiGenT "
                              "filenames.txt + light_directions.txt, and not exactly one .lp file")
    if p.suffix.lower() == ".lp":
        return _load_lp(p, color_space)
    if p.suffix.lower() == ".json":
        return _load_ist(p, color_space, require_images)
    if p.name in DILIGENT_FILES and all(_kind(p.parent / f) == "file" for f in DILIGENT_FILES):
        return _load_diligent(p.parent, color_space)
    raise CaptureError(p, "unknown capture file type (expected a folder, capture.json or .lp)")


# ---------------------------------------------------------------- small validators

_show = quote        # every quoted value is cut (errors.quote)


def _kind(path, entry=None):
    """paths.kind, its problems as a CaptureError naming the path."""
    try:
        return kind(path)
    except PathProblem as exc:
        raise CaptureError(path, str(exc), entry) from None


def _contained(root, rel, file, label, what="path"):
    """paths.inside, its problems as a CaptureError naming the manifest and the entry."""
    try:
        return inside(root, rel)
    except PathProblem as exc:
        text = str(exc)
        raise CaptureError(file, text if what == "path" else f"{what} {text}", label) from None


def _in_range(x, lo, hi):
    return x == 0 or lo <= abs(x) <= hi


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
    if np.max(np.abs(vec)) > MAX_POSITION_M:
        raise CaptureError(file, f"{what} position {_fmt(vec)} m is more than {MAX_POSITION_M:g} m "
                                 "away: give a distant emitter as a 'direction'", label)
    return Emitter("point", vec)


def _intensity(value, file, label, what="light_intensity"):
    if _is_number(value):
        value = [value] * 3
    a = _finite_vec(value)
    if a is None or np.any(a < 0) or not np.any(a > 0):
        raise CaptureError(file, f"{what} {_show(value)} must be 3 finite numbers >= 0, not all 0 "
                                 "(RGB)", label)
    if not all(_in_range(x, *SCALE_RANGE) for x in a):
        raise CaptureError(file, f"{what} {_show(value)}: each value must be 0 or between "
                                 f"{SCALE_RANGE[0]:g} and {SCALE_RANGE[1]:g} (float32 images lose "
                                 "it beyond)", label)
    return a


def _exposure(value, file, label):
    if not _is_number(value) or not math.isfinite(value) or value <= 0:
        raise CaptureError(file, f"exposure {_show(value)} must be a finite positive number", label)
    if not _in_range(value, *SCALE_RANGE):
        raise CaptureError(file, f"exposure {_show(value)} must be between {SCALE_RANGE[0]:g} and "
                                 f"{SCALE_RANGE[1]:g} (float32 images lose it beyond)", label)
    return float(value)


def _grazing(emitter, size_m):
    """The smallest positive cos(theta) of an emitter over the sample (centre and corners)."""
    if emitter.kind == "distant":
        return float(emitter.vec[2])
    pts = np.vstack([np.zeros((1, 3)), _corner_positions(size_m)])
    d = emitter.vec[None, :] - pts
    cos = d[:, 2] / np.linalg.norm(d, axis=1).clip(1e-300)
    return float(cos[cos > 0].min())


def _warn_grazing(manifest, entries, size_m):
    """One warning naming the entries with a light or a view within ~1 deg of the plane."""
    low = [f"{e.label} {what}" for e in entries for what, em in (("light", e.light), ("view", e.view))
           if _grazing(em, size_m) < GRAZING_Z]
    if low:
        shown = ", ".join(low[:5]) + (f" and {len(low) - 5} more" if len(low) > 5 else "")
        warn(f"{manifest}: {len(low)} light or view direction(s) at grazing incidence (z < "
             f"{GRAZING_Z:g}, within {math.degrees(math.asin(GRAZING_Z)):.1f} deg of the sample "
             f"plane): {shown}; their observations are unreliable")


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
    """(H, W) bool, True where any colour channel is non-zero; refused when none is."""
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
    mask = np.any(img.rgb > 0, axis=2)
    if not mask.any():
        raise CaptureError(mask_file, "the mask is 0 everywhere: it selects no texel", "mask")
    return mask


def _check_memory(file, size):
    """Refuse images whose header size would not fit in memory (before any allocation)."""
    try:
        budget.check(budget.load_bytes(*size), f"{file}: reading one {size[0]}x{size[1]} image",
                     "use smaller images (crop or downscale the capture)")
    except budget.MemoryBudgetError as exc:
        raise CaptureError(file, exc.problem) from None


# ---------------------------------------------------------------- ist-capture v1

def _no_duplicates(pairs):
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise _Duplicate(dup)
    return dict(pairs)


class _Duplicate(ValueError):
    pass


def _parse_int(text):
    """JSON integers; a huge one becomes a float (inf past 1e308, refused later as not
    finite) instead of Python's int-size ValueError or a float conversion overflow."""
    return int(text) if len(text) <= MAX_INT_DIGITS else float(text)


def _read_small(file, subject, what):
    """The bytes of a manifest or list file of at most MAX_MANIFEST_BYTES; CaptureError
    when it cannot be read or is larger (`subject` names the file in the message, `what`
    says what a larger file is not)."""
    try:
        with open(file, "rb") as fh:
            data = fh.read(MAX_MANIFEST_BYTES + 1)
    except OSError as exc:
        raise CaptureError(file, f"cannot read{' ' + subject if subject else ''} ({reason(exc)})") from None
    if len(data) > MAX_MANIFEST_BYTES:
        raise CaptureError(file, f"{subject + ' is ' if subject else ''}larger than "
                                 f"{MAX_MANIFEST_BYTES >> 20} MiB: not {what}")
    return data


def _read_json(manifest):
    """The parsed manifest: a UTF-8 (optional BOM) JSON object of at most
    MAX_MANIFEST_BYTES, no key twice in one object; CaptureError otherwise."""
    data = _read_small(manifest, "manifest", "a capture manifest")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise CaptureError(manifest, f"manifest is not UTF-8 text (byte {exc.start})") from None
    try:
        doc = json.loads(text, parse_int=_parse_int, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise CaptureError(manifest, f"manifest is not valid JSON: {exc.msg} at line {exc.lineno}, "
                                     f"column {exc.colno}") from None
    except _Duplicate as exc:
        raise CaptureError(manifest, f"manifest has the key {quote(exc.args[0])} twice in one "
                                     "object") from None
    except RecursionError:
        raise CaptureError(manifest, "manifest nests lists or objects too deeply") from None
    return doc


def _load_ist(manifest, color_space_override, require_images=True):
    """An ist-capture v1 (docs/capture-format.md): the manifest's header, its entries,
    then the image size from the headers of the images (only those present unless
    require_images) and the mask. Checks run in that order; the first failure is the
    one CaptureError raised."""
    root = manifest.parent
    doc = _ist_header(manifest)
    cs = _ist_color_space(doc, manifest, color_space_override)
    size_m = _ist_size_m(doc, manifest)
    name = doc.get("name", "")
    if not isinstance(name, str):
        raise CaptureError(manifest, f"'name' must be text, got {_show(name)}")
    entries = _ist_entries(_ist_images(doc, manifest), root, manifest, size_m)
    _warn_grazing(manifest, entries, size_m)

    mask_file = None
    if "mask" in doc:
        m = doc["mask"]
        if not isinstance(m, str) or not m.strip():
            raise CaptureError(manifest, f"'mask' must be a path, got {_show(m)}")
        mask_file = _contained(root, m, manifest, "mask", "mask")

    present = entries if require_images else [e for e in entries
                                              if _kind(e.file, e.label) == "file"]
    width, height = _image_headers(manifest, present) if present else (0, 0)
    _check_memory(manifest, (width, height))
    extras = {}
    if mask_file is not None and width:
        mask = _read_mask(mask_file, (width, height))
        extras["mask"] = mask_file
    else:
        mask = np.ones((height, width), dtype=bool)
    return Capture(path=manifest, root=root, layout="ist-capture", width=width, height=height,
                   entries=entries, mask=mask, color_space=cs, size_m=size_m, name=name,
                   planar=True, extras=extras)


def rectified_folder(manifest):
    """Where `rectify` puts the rectified capture of a raw one by default: a sibling
    folder named after the raw capture's folder, "<folder>_rectified"."""
    folder = Path(manifest).resolve().parent
    return folder.with_name(folder.name + "_rectified")


def rectify_command(manifest):
    """The exact command that turns the raw capture of `manifest` into a rectified one."""
    folder = Path(manifest).resolve().parent
    return f"python -m ist_addon rectify {shlex.quote(str(folder))} -o " \
           f"{shlex.quote(str(rectified_folder(manifest)))}"


def _ist_header(manifest):
    """The manifest's JSON object, once it is a regular file of format FORMAT, version
    VERSION and rectified (the only kind version 1 knows)."""
    k = _kind(manifest)
    if k != "file":
        raise CaptureError(manifest, "manifest not found" if k == "missing" else
                           f"manifest is not a regular file (a {'folder' if k == 'dir' else 'device or pipe'})")
    doc = _read_json(manifest)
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
    if doc.get("rectified", None) is False:
        raise CaptureError(manifest, "'rectified' must be true in version 1, found false: "
                                     "a raw capture of photographs; rectify it first with "
                                     + rectify_command(manifest))
    if doc.get("rectified", None) is not True:
        found = "missing" if "rectified" not in doc else _show(doc["rectified"])
        raise CaptureError(manifest, f"'rectified' must be true in version 1, found {found}")
    return doc


def _ist_color_space(doc, manifest, override):
    """The colour space, "linear" (the default) or "srgb"; an override must agree with it."""
    cs = doc.get("color_space", "linear")
    if cs not in COLOR_SPACES:
        raise CaptureError(manifest, f"unknown color_space {_show(cs)} (expected \"linear\" or \"srgb\")")
    if override is not None and override != cs:
        raise CaptureError(manifest, f"color_space {_show(cs)} in the manifest disagrees with the "
                                     f"requested {override!r}")
    return cs


def _ist_size_m(doc, manifest):
    """(width, height) of the sample in metres, within SIZE_M_RANGE, or None when not given."""
    if "size_m" not in doc:
        return None
    a = _finite_vec(doc["size_m"], 2)
    if a is None or np.any(a <= 0):
        raise CaptureError(manifest, f"size_m {_show(doc['size_m'])} must be 2 finite positive "
                                     "numbers (width, height in meters)")
    if np.any(a < SIZE_M_RANGE[0]) or np.any(a > SIZE_M_RANGE[1]):
        raise CaptureError(manifest, f"size_m {_show(doc['size_m'])} must be between "
                                     f"{SIZE_M_RANGE[0]:g} and {SIZE_M_RANGE[1]:g} m")
    return (float(a[0]), float(a[1]))


def _ist_images(doc, manifest):
    """The non-empty 'images' list."""
    images = doc.get("images", None)
    if images is None:
        raise CaptureError(manifest, "no 'images' list: a capture needs at least one image")
    if not isinstance(images, list):
        raise CaptureError(manifest, f"'images' must be a list, got {type(images).__name__}")
    if not images:
        raise CaptureError(manifest, "'images' is empty: a capture needs at least one image")
    return images


def _ist_entries(images, root, manifest, size_m):
    """One Entry per image object: its own file inside root, its light and view (a
    position needs size_m; each above the sample plane), intensity and exposure."""
    entries, seen = [], {}
    for i, item in enumerate(images):
        if not isinstance(item, dict):
            raise CaptureError(manifest, f"image entry must be an object, got {_show(item)}",
                               f"entry {i}")
        rel = item.get("file", None)
        if not isinstance(rel, str) or not rel.strip():
            raise CaptureError(manifest, f"'file' must be a non-empty path, got {_show(rel)}",
                               f"entry {i}")
        label = entry_label(i, rel)
        file = _contained(root, rel, manifest, label)
        if file in seen:
            raise CaptureError(manifest, f"file {quote(rel)} is also the file of "
                                         f"{entries[seen[file]].label}: each entry needs its own image",
                               label)
        seen[file] = len(entries)
        for k in ("light", "view"):
            if k not in item:
                raise CaptureError(manifest, f"missing '{k}'", label)
        light = _emitter(item["light"], manifest, label, "light")
        view = _emitter(item["view"], manifest, label, "view")
        intensity = _intensity(item.get("light_intensity", [1.0, 1.0, 1.0]), manifest, label)
        exposure = _exposure(item.get("exposure", 1.0), manifest, label)
        for em, what in ((light, "light"), (view, "view")):
            if em.kind == "point" and size_m is None:
                raise CaptureError(manifest, f"size_m is missing but the {what} is given as a "
                                             "position: size_m is required to place the texels", label)
        _check_above(light, size_m, manifest, label, "light")
        _check_above(view, size_m, manifest, label, "view (camera)")
        entries.append(Entry(index=i, name=rel, file=file, light=light, view=view,
                             intensity=intensity, exposure=exposure))
    return entries


# ---------------------------------------------------------------- DiLiGenT

def _text_lines(file):
    """[(line number, stripped text)] of the non-empty lines of a text file."""
    if _kind(file) != "file":
        raise CaptureError(file, "not found" if _kind(file) == "missing" else "not a regular file")
    data = _read_small(file, "", "a capture list")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise CaptureError(file, "not UTF-8 text") from None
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
            raise CaptureError(file, f"line {n}: expected {ncols} numbers, got {quote(ln)}")
        rows.append((n, vals))
    return rows


def _distant_light(vals, file, line, label):
    """A distant light toward the direction `vals` read at `line` of `file` (DiLiGenT and
    .lp lists): a finite non-zero vector, above the sample plane."""
    vec = _direction(vals)
    if vec is None:
        raise CaptureError(file, f"line {line}: light direction {_fmt(vals)} is not a finite "
                                 "non-zero vector", label)
    light = Emitter("distant", vec)
    _check_above(light, None, file, label, "light")
    return light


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
    if _kind(ints_file) == "file":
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
        file = _contained(folder, rel, names_file, label)
        light = _distant_light(d, dirs_file, ln_d, label)
        intensity = _intensity(inten, ints_file, label, f"line {ln_i}: light intensity")
        entries.append(Entry(index=i, name=rel, file=file, light=light, view=view,
                             intensity=intensity, exposure=1.0))
    width, height = _image_headers(names_file, entries)
    _check_memory(names_file, (width, height))
    extras = {}
    mask_file = folder / "mask.png"
    if _kind(mask_file, "mask") != "missing":
        mask = _read_mask(_contained(folder, "mask.png", mask_file, "mask", "mask"), (width, height))
        extras["mask"] = mask_file
    else:
        mask = np.ones((height, width), dtype=bool)
    gt = folder / "Normal_gt.mat"
    if _kind(gt, "normals_gt") == "file":
        extras["normals_gt"] = _contained(folder, gt.name, gt, "normals_gt", "normals_gt")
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
        raise CaptureError(lp, f"line {n0}: expected the image count, got {quote(first)}") from None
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
            raise CaptureError(lp, f"line {n}: expected 'filename lx ly lz', got {quote(ln)}",
                               f"entry {i}")
        rel = ln.rsplit(None, 3)[0]
        label = entry_label(i, rel)
        file = _lp_image(root, rel, lp, label)
        light = _distant_light(vals, lp, n, label)
        entries.append(Entry(index=i, name=rel, file=file, light=light, view=view,
                             intensity=one.copy(), exposure=1.0))
    width, height = _image_headers(lp, entries)
    _check_memory(lp, (width, height))
    mask = np.ones((height, width), dtype=bool)
    return Capture(path=lp, root=root, layout="rti-lp", width=width, height=height,
                   entries=entries, mask=mask, color_space=color_space or "linear", size_m=None,
                   name=lp.stem, planar=True, extras={})


def _lp_image(root, rel, lp, label):
    """Relative names must stay inside the folder. Absolute names (often written by the
    capture machine, e.g. C:\\rti\\img_01.jpg) fall back to the file name beside the .lp."""
    norm = rel.replace("\\", "/")
    drive = len(norm) > 1 and norm[1] == ":"
    if norm.startswith("/") or drive:
        if not drive:
            try:
                return inside(root, norm)
            except PathProblem:
                pass
        return _contained(root, norm.rsplit("/", 1)[-1], lp, label)
    return _contained(root, norm, lp, label)


# ---------------------------------------------------------------- pixels

def read_image(capture, entry, rows=None):
    """(rgb, valid) of one entry: rgb float32 (H,W,3) linear radiance after colour decoding
    and division by exposure (not by light intensity); valid bool (H,W,3), False where an
    integer channel is saturated (read-only; shared between float images).
    rows=(r0, r1): only those image rows, (r1 - r0, W, 3), the same values bit for bit."""
    try:
        img = read_pixels(entry.file, expect_size=(capture.width, capture.height), rows=rows)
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
    return [f for f in files if _kind(f) == "file"]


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
