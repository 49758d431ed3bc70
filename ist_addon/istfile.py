"""The `.ist` folder: tree.json plus leaves (EXR maps, JSON curves), written atomically.

Layout:
    tree.json            schema version, structure, options, provenance, errors per level
    weights/00.exr ...   one weight map per term, capture texel grid, row 0 on top
    mask.exr             1 = texel of the sample (when present)
    normals.exr          Tree 3 (when present): unit normals, sample frame, xyz floats
    normal_map.exr       the same normals as a tangent-space normal map for Blender's
                         Normal Map node: 0.5 n + 0.5, OpenGL (+Y = green = +V, the top
                         row), float32 (normal_map.py explains the tangent space)
    tangents.exr         Tree 3 (when present): unit tangents, sample frame, xyz floats;
                         the sample frame is the plane's tangent space, so this is also
                         the tangent map in (T, B, N) coordinates
    maps/*.exr           2D-and-up leaves; an N-D table is stored as (n0, n1*...*nk) pixels
    curves/*.json        1D leaves: {"axis", "x", "values", "space"}

Loading validates the schema, every shape and that every value is finite, and raises
ISTError naming the file and the problem.
"""

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .errors import ISTError
from . import normal_map
from .imageio import ImageReadError, read_pixels, write_exr
from .tree import AXES, LEVELS, SPACES, Basis, Leaf, ShadeTree, Term

FORMAT = "ist-tree"
SCHEMA_VERSION = 1


class TreeFileError(ISTError):
    def __init__(self, file, problem):
        super().__init__(f"{file}: {problem}")


# ---------------------------------------------------------------- writing

def _write_json(path, obj):
    path.write_text(json.dumps(obj, indent=1, allow_nan=False))


def _leaf_ref(folder, leaf, stem):
    ref = {"axes": list(leaf.axes), "space": leaf.space, "role": leaf.role,
           "channels": int(leaf.channels)}
    if leaf.is_curve:
        rel = f"curves/{stem}.json"
        _write_json(folder / rel, {"axis": leaf.axes[0], "x": leaf.coords[0].tolist(),
                                   "values": leaf.values.astype(float).tolist(),
                                   "space": leaf.space})
        ref.update(type="curve", file=rel)
    else:
        rel = f"maps/{stem}.exr"
        shape = leaf.values.shape[:-1]
        img = leaf.values.reshape(shape[0], int(np.prod(shape[1:])), leaf.channels)
        write_exr(folder / rel, img)
        ref.update(type="map", file=rel, shape=list(shape),
                   coords=[c.tolist() for c in leaf.coords])
    return ref


def _tree_json(folder, tree):
    K = tree.n_terms
    weights = []
    for t in range(K):
        rel = f"weights/{t:02d}.exr"
        write_exr(folder / rel, tree.weights[t])
        weights.append({"file": rel, "channels": int(tree.weights.shape[-1])})
    bases = []
    for b, basis in enumerate(tree.bases):
        entry = {"tabular": None, "terms": []}
        if basis.tabular is not None:
            entry["tabular"] = _leaf_ref(folder, basis.tabular, f"b{b}_tabular")
        for l, term in enumerate(basis.terms):
            leaves = [_leaf_ref(folder, leaf, f"b{b}_t{l}_{i}_{leaf.role or 'leaf'}")
                      for i, leaf in enumerate(term.leaves)]
            entry["terms"].append({"kind": term.kind, "leaves": leaves})
        bases.append(entry)
    extra = {}
    for name in ("mask", "normals", "tangents"):
        arr = getattr(tree, name)
        if arr is not None:
            write_exr(folder / f"{name}.exr", np.asarray(arr, dtype=np.float32))
            extra[name] = f"{name}.exr"
        else:
            extra[name] = None
    extra["normal_map"] = None
    if tree.normals is not None:
        write_exr(folder / "normal_map.exr", normal_map.encode(tree.normals))
        extra["normal_map"] = "normal_map.exr"
    H, W = tree.shape
    return {"format": FORMAT, "schema_version": SCHEMA_VERSION, "level": tree.level,
            "n_terms": K, "texels": [int(H), int(W)],
            "size_m": list(tree.size_m) if tree.size_m else None,
            "weights": weights, "bases": bases, **extra,
            "options": tree.options, "provenance": tree.provenance, "errors": tree.errors}


def save_tree(tree, path):
    """Write `tree` to the folder `path` atomically: a temporary sibling, then a rename.

    An existing tree at `path` is replaced only once the new one is complete; a crash
    at any point leaves either the old folder or the new one, never a mixture.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ISTError(f"{path}: folder {parent} does not exist")
    if path.exists() and not (path / "tree.json").is_file():
        raise ISTError(f"{path}: exists and is not a shade tree; refusing to replace it")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    try:
        for sub in ("weights", "maps", "curves"):
            (tmp / sub).mkdir()
        _write_json(tmp / "tree.json", _tree_json(tmp, tree))
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=parent))
            os.replace(path, old / "tree")
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


# ---------------------------------------------------------------- reading

def _read_map(folder, rel, what):
    f = (folder / rel).resolve()
    if folder.resolve() not in f.parents:
        raise TreeFileError(folder / "tree.json", f"{what}: path {rel!r} escapes the tree folder")
    try:
        img = read_pixels(f)
    except ImageReadError as exc:
        raise TreeFileError(f, f"{what}: {exc.problem}") from None
    a = img.rgb
    if img.header.nchannels == 1 or _is_gray(img.header):
        a = a[..., :1]
    if not np.all(np.isfinite(a)):
        raise TreeFileError(f, f"{what}: {int(np.count_nonzero(~np.isfinite(a)))} non-finite values")
    return a


def _is_gray(h):
    names = [n.split(".")[-1].upper() for n in h.channelnames]
    return not all(c in names for c in "RGB")


def _need(d, key, typ, where):
    if key not in d:
        raise TreeFileError(where, f"missing key {key!r}")
    v = d[key]
    if not isinstance(v, typ):
        raise TreeFileError(where, f"key {key!r} should be {getattr(typ, '__name__', typ)}, got {type(v).__name__}")
    return v


def _load_leaf(folder, ref, where):
    kind = _need(ref, "type", str, where)
    axes = _need(ref, "axes", list, where)
    for ax in axes:
        if ax not in AXES:
            raise TreeFileError(where, f"unknown axis {ax!r}")
    space = ref.get("space", "linear")
    if space not in SPACES:
        raise TreeFileError(where, f"unknown colour space {space!r}")
    rel = _need(ref, "file", str, where)
    if kind == "curve":
        f = folder / rel
        try:
            data = json.loads(f.read_text())
        except FileNotFoundError:
            raise TreeFileError(f, f"{where}: curve file missing") from None
        except json.JSONDecodeError as exc:
            raise TreeFileError(f, f"not JSON ({exc.msg} at line {exc.lineno})") from None
        x = np.asarray(data.get("x"), dtype=np.float64)
        vals = np.asarray(data.get("values"), dtype=np.float64)
        if x.ndim != 1 or x.size < 2 or vals.ndim != 2 or vals.shape[0] != x.size:
            raise TreeFileError(f, f"curve needs x (n>=2) and values (n, channels); got {x.shape} and {vals.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(vals))):
            raise TreeFileError(f, "curve has non-finite values")
        if np.any(np.diff(x) <= 0):
            raise TreeFileError(f, "curve x values must increase")
        return Leaf(axes, (x,), vals, space=space, role=ref.get("role", ""))
    if kind == "map":
        shape = [int(s) for s in _need(ref, "shape", list, where)]
        coords = _need(ref, "coords", list, where)
        if len(shape) != len(axes) or len(coords) != len(axes):
            raise TreeFileError(where, f"map has {len(axes)} axes but shape {shape} and {len(coords)} coordinate lists")
        for ax, n, c in zip(axes, shape, coords):
            if len(c) != n:
                raise TreeFileError(where, f"axis {ax}: {len(c)} coordinates for {n} samples")
        a = _read_map(folder, rel, where)
        C = int(ref.get("channels", a.shape[-1]))
        want = (shape[0], int(np.prod(shape[1:])))
        if a.shape[:2] != want or a.shape[-1] < C:
            raise TreeFileError(folder / rel, f"{where}: image is {a.shape[1]}x{a.shape[0]}x{a.shape[-1]}, expected {want[1]}x{want[0]}x{C}")
        return Leaf(axes, coords, a[..., :C].reshape(*shape, C), space=space, role=ref.get("role", ""))
    raise TreeFileError(where, f"unknown leaf type {kind!r}")


def _texel_map(folder, doc, name, H, W, chans):
    rel = doc.get(name)
    if not rel:
        return None, None
    if not isinstance(rel, str):
        raise TreeFileError(folder / "tree.json", f"key {name!r} should be a file name or null")
    a = _read_map(folder, rel, name)
    if a.shape[:2] != (H, W) or a.shape[-1] < chans:
        raise TreeFileError(folder / rel, f"{name} is {a.shape[1]}x{a.shape[0]}x{a.shape[-1]}, "
                            f"expected {W}x{H}x{chans}")
    return a[..., :chans], folder / rel


def _unit(a, f, name, where):
    dev = np.abs(np.linalg.norm(a.astype(np.float64), axis=-1) - 1.0)
    dev = dev if where is None else dev[where]
    bad = int(np.count_nonzero(dev > 1e-3))
    if bad:
        raise TreeFileError(f, f"{name}: {bad} texels are not unit vectors (length off by up to "
                            f"{dev.max():.3g})")
    return a


def _frame_maps(folder, doc, H, W):
    """mask, normals, tangents; normal_map.exr is checked against normals.exr, or stands
    in for it when tree.json has "normals": null (a replaced, e.g. painted, map). Unit
    length is required inside the mask only (outside it the maps carry nothing)."""
    mask, _ = _texel_map(folder, doc, "mask", H, W, 1)
    n, fn = _texel_map(folder, doc, "normals", H, W, 3)
    t, ft = _texel_map(folder, doc, "tangents", H, W, 3)
    c, fc = _texel_map(folder, doc, "normal_map", H, W, 3)
    inside = None if mask is None else mask[..., 0] > 0.5
    if n is not None:
        _unit(n, fn, "normals", inside)
    if t is not None:
        _unit(t, ft, "tangents", inside)
    if c is not None:
        why = normal_map.problem(c, inside)
        if why:
            raise TreeFileError(fc, f"normal_map: {why}")
        decoded = normal_map.decode(c)
        if n is None:
            n = decoded
        else:
            deg = normal_map.disagreement_deg(n, decoded, inside)
            if deg > normal_map.AGREE_DEG:
                raise TreeFileError(fc, f"normal_map disagrees with {fn.name} by up to {deg:.2f} "
                                    "degrees; to use an edited normal map, set \"normals\": null "
                                    "in tree.json (the normals are then decoded from it)")
    if t is not None and n is None:
        raise TreeFileError(ft, "tangents without normals (normals.exr or normal_map.exr)")
    return {"mask": inside, "normals": n, "tangents": t}


def load_tree(path):
    """Read and validate a `.ist` folder (or its tree.json) into a ShadeTree."""
    path = Path(path)
    folder = path.parent if path.name == "tree.json" else path
    manifest = folder / "tree.json"
    try:
        doc = json.loads(manifest.read_text())
    except FileNotFoundError:
        raise TreeFileError(manifest, "not found (is this a .ist folder?)") from None
    except json.JSONDecodeError as exc:
        raise TreeFileError(manifest, f"not JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise TreeFileError(manifest, f"format should be {FORMAT!r}, found {doc.get('format') if isinstance(doc, dict) else doc!r}")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise TreeFileError(manifest, f"schema_version {doc.get('schema_version')!r} is not supported (this version reads {SCHEMA_VERSION})")
    level = _need(doc, "level", str, manifest)
    if level not in LEVELS:
        raise TreeFileError(manifest, f"level {level!r} is not one of {', '.join(LEVELS)}")
    H, W = [int(v) for v in _need(doc, "texels", list, manifest)]
    wrefs = _need(doc, "weights", list, manifest)
    brefs = _need(doc, "bases", list, manifest)
    K = _need(doc, "n_terms", int, manifest)
    if not (K == len(wrefs) == len(brefs)) or K < 1:
        raise TreeFileError(manifest, f"n_terms {K} but {len(wrefs)} weight maps and {len(brefs)} bases")
    weights = []
    for t, ref in enumerate(wrefs):
        a = _read_map(folder, _need(ref, "file", str, manifest), f"weight map {t}")
        if a.shape[:2] != (H, W):
            raise TreeFileError(folder / ref["file"], f"weight map {t} is {a.shape[1]}x{a.shape[0]}, texel grid is {W}x{H}")
        weights.append(a[..., :int(ref.get("channels", a.shape[-1]))])
    if len({w.shape for w in weights}) != 1:
        raise TreeFileError(manifest, "weight maps disagree in channel count")
    bases = []
    for b, bref in enumerate(brefs):
        where = f"basis {b}"
        tab = bref.get("tabular")
        tabular = _load_leaf(folder, tab, f"{where} tabular") if tab else None
        terms = []
        for l, tref in enumerate(_need(bref, "terms", list, manifest)):
            leaves = [_load_leaf(folder, lr, f"{where} term {l} leaf {i}")
                      for i, lr in enumerate(_need(tref, "leaves", list, manifest))]
            terms.append(Term(leaves, kind=tref.get("kind", "")))
        if not terms and tabular is None:
            raise TreeFileError(manifest, f"{where} has neither terms nor a tabular BRDF")
        bases.append(Basis(terms, tabular))
    extra = _frame_maps(folder, doc, H, W)
    return ShadeTree(weights=np.stack(weights), bases=bases, level=level,
                     size_m=tuple(doc["size_m"]) if doc.get("size_m") else None,
                     options=doc.get("options", {}), provenance=doc.get("provenance", {}),
                     errors=doc.get("errors", {}), **extra)
