"""Direction coverage of a capture for the panel: the core's inspect summary without
pixels, cached per path (and the manifest's modification time)."""

import os

_CACHE = {}


def _stamp(path):
    for p in (path, os.path.join(path, "capture.json")):
        try:
            st = os.stat(p)
        except OSError:
            continue
        if not os.path.isdir(p):
            return st.st_mtime_ns
    return None


def expose_bundled():
    """Blender's bundled OpenImageIO on sys.path (a no-op in the Blender executable)."""
    try:
        import bpy
        bpy.utils.expose_bundled_modules()
    except (ImportError, AttributeError):
        pass


def summary(path):
    """{'ok': True, 'images', 'lights', 'views', 'light_zenith', 'view_zenith'} or
    {'ok': False, 'error': text}; None for an empty path."""
    if not path:
        return None
    path = os.path.abspath(path)
    key = (path, _stamp(path))
    if key in _CACHE:
        return _CACHE[key]
    expose_bundled()
    from ..ist_addon.capture import load_capture
    from ..ist_addon.errors import ISTError
    from ..ist_addon.inspect_cmd import summarize
    try:
        s = summarize(load_capture(path), pixels=False)
        out = {"ok": True, "images": s["images"], "resolution": s["resolution"],
               "lights": s["light_coverage"]["distinct"], "views": s["view_coverage"]["distinct"],
               "light_zenith": s["light_coverage"]["zenith_deg"],
               "view_zenith": s["view_coverage"]["zenith_deg"], "size_m": s["size_m"]}
    except ISTError as exc:
        out = {"ok": False, "error": str(exc)}
    except Exception as exc:           # noqa: BLE001 (a panel must draw whatever the file is)
        out = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    _CACHE[key] = out
    return out
