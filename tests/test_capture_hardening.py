"""Hostile and careless captures (issue 13, items 1, 3, 5, 6, 7): each is refused before
any work with one message naming the file, the entry and the problem (exit 2, no
traceback), or accepted with one warning; memory bombs are refused from the headers."""

import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from capture_fixtures import (default_entries, ramp, repo_root, run_inspect, write_capture,
                              write_diligent, write_exr_raw, write_oiio)
from ist_addon import budget
from ist_addon.capture import load_capture
from ist_addon.decompose import Options
from ist_addon.errors import (MESSAGE_LIMIT, CaptureError, ISTError, ISTWarning, entry_label,
                              quote)


def _entries(**change):
    es = default_entries()
    es[1].update(change)
    return es


def _capture(d, entries=None, **kw):
    """A capture whose three images are written whatever the entries' names are."""
    write_capture(d, entries=entries or default_entries(), write_images=False, **kw)
    for i in range(3):
        write_exr_raw(d / f"images/{i:04d}.exr", ramp(scale=1.0 + i))
    return d


def _set_raw(d, old, new):
    p = d / "capture.json"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))


def _bomb(path, w=20000, h=20000, pad=0):
    """A one-pixel EXR whose header declares w x h (a 386-byte memory bomb), padded with
    `pad` zero bytes so that its size no longer gives it away."""
    write_exr_raw(path, ramp(1, 1))
    data = bytearray(Path(path).read_bytes())
    for key in (b"dataWindow\0box2i\0", b"displayWindow\0box2i\0"):
        i = data.index(key) + len(key) + 4
        data[i:i + 16] = struct.pack("<iiii", 0, 0, w - 1, h - 1)
    Path(path).write_bytes(bytes(data) + bytes(pad))
    return path


def _bombs(d, pad=0):
    es = default_entries(8)
    for i, e in enumerate(es):
        th, ph = np.radians(10 + 8 * i), np.radians(45 * i)
        e["light"] = {"direction": [float(np.sin(th) * np.cos(ph)), float(np.sin(th) * np.sin(ph)),
                                    float(np.cos(th))]}
    write_capture(d, entries=es, write_images=False)
    for e in es:
        _bomb(d / e["file"], pad=pad)
    return d


def _one_line(proc):
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def _cli(*args, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(repo_root()))
    return subprocess.run([sys.executable, "-m", "ist_addon", *map(str, args)], capture_output=True,
                          text=True, cwd=str(repo_root()), env=env, timeout=timeout)


# ---------------------------------------------------------------- item 3: the loader

def _nul(d):
    _capture(d, _entries(file="images/00\u000001.exr"))


def _loop(d):
    _capture(d, _entries(file="images/loop.exr"))
    os.symlink("loop.exr", d / "images/loop.exr")


def _long_name(d):
    _capture(d, _entries(file="images/" + "a" * 300 + ".exr"))


def _digits(n, key="exposure"):
    def build(d):
        _capture(d, _entries(**{key: 12345}))
        _set_raw(d, "12345", "9" * n)
    return build


def _deep(d):
    _capture(d)
    (d / "capture.json").write_text("[" * 200000 + "]" * 200000)


def _zero_mask(d):
    _capture(d, manifest_extra={"mask": "mask.png"})
    write_oiio(d / "mask.png", np.zeros((6, 8), np.uint8))


def _empty_image(d):
    _capture(d)
    (d / "images/0001.exr").write_bytes(b"")


def _dup_key(d):
    _capture(d)
    _set_raw(d, '"format": "ist-capture",', '"format": "ist-capture", "format": "ist-capture",')


def _dup_file(d):
    es = default_entries()
    es[2]["file"] = es[1]["file"]
    _capture(d, es)


def _surrogate(d):
    _capture(d)
    _set_raw(d, '"images/0001.exr"', '"images/\\ud800.exr"')


def _newline(d):
    _capture(d, _entries(file="images/a\nb.exr"))


def _fifo(d):
    _capture(d)
    (d / "images/0001.exr").unlink()
    os.mkfifo(d / "images/0001.exr")


def _huge_manifest(d):
    _capture(d, manifest_extra={"pad": " "})
    with open(d / "capture.json", "r+b") as fh:      # sparse: 65 MiB of nothing on disk
        fh.truncate(65 << 20)


LOADER = {
    "nul_in_name": (_nul, ["capture.json", "entry 1", "contains a NUL byte"]),
    "symlink_loop": (_loop, ["capture.json", "entry 1 (images/loop.exr)", "symbolic link loop"]),
    "name_300_chars": (_long_name, ["entry 1", "file name too long"]),
    "int_400_digits": (_digits(400), ["capture.json", "entry 1 (images/0001.exr)", "exposure Infinity",
                                      "finite positive"]),
    "int_5000_digits": (_digits(5000), ["capture.json", "entry 1 (images/0001.exr)", "exposure Infinity"]),
    "int_400_digits_intensity": (_digits(400, "light_intensity"), ["entry 1", "light_intensity"]),
    "json_200000_deep": (_deep, ["capture.json", "nests lists or objects too deeply"]),
    "zero_mask": (_zero_mask, ["mask.png", "mask", "0 everywhere", "no texel"]),
    "empty_image": (_empty_image, ["0001.exr", "entry 1 (images/0001.exr)", "empty (0 bytes)"]),
    "duplicate_key": (_dup_key, ["capture.json", 'key "format" twice']),
    "duplicate_file": (_dup_file, ["capture.json", "entry 2 (images/0001.exr)", "also the file of entry 1"]),
    "surrogate_name": (_surrogate, ["capture.json", "entry 1", "cannot encode"]),
    "newline_name": (_newline, ["entry 1 (\"images/a\\nb.exr\")", "image file not found"]),
    "fifo_image": (_fifo, ["0001.exr", "entry 1 (images/0001.exr)", "not a regular file"]),
    "manifest_65_mib": (_huge_manifest, ["capture.json", "larger than 64 MiB"]),
}


def _refusal(tmp_path, build):
    """The CaptureError message of loading the capture build(tmp_path / 'cap') makes."""
    d = tmp_path / "cap"
    build(d)
    with pytest.raises(CaptureError) as ei:
        load_capture(d)
    return str(ei.value)


@pytest.mark.parametrize("case", sorted(LOADER))
def test_loader_refuses_with_one_line(tmp_path, case):
    build, fragments = LOADER[case]
    msg = _refusal(tmp_path, build)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    assert "\n" not in msg and len(msg) <= MESSAGE_LIMIT + 100


@pytest.mark.parametrize("case", ["nul_in_name", "symlink_loop", "name_300_chars", "int_5000_digits",
                                  "json_200000_deep", "zero_mask", "surrogate_name", "newline_name"])
def test_loader_cli_exit_2(tmp_path, case):
    build, fragments = LOADER[case]
    d = tmp_path / "cap"
    build(d)
    proc = run_inspect(d)
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)
    assert fragments[-1] in line


def test_bom_manifest_is_read(tmp_path):
    d = _capture(tmp_path / "cap")
    p = d / "capture.json"
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    assert load_capture(d).n_images == 3


def _as_nobody():
    """The command prefix that runs a child without root's permission override."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("root without setpriv: file permissions cannot be tested")
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]


@pytest.fixture
def public_tmp():
    """A folder another user can traverse (pytest's tmp_path is private to root)."""
    d = Path(tempfile.mkdtemp(prefix="ist-perm-"))
    os.chmod(d, 0o755)
    yield d
    subprocess.run(["chmod", "-R", "u+rwx", str(d)], check=False)
    shutil.rmtree(d, ignore_errors=True)


@pytest.mark.parametrize("what", ["folder", "image", "mask"])
def test_permission_denied(public_tmp, what):
    d = public_tmp / "cap"
    _capture(d, manifest_extra={"mask": "mask.png"})
    write_oiio(d / "mask.png", np.full((6, 8), 255, np.uint8))
    os.chmod(d / "images", 0o755)
    for p in list(d.rglob("*")) + [d]:
        os.chmod(p, 0o755 if p.is_dir() else 0o644)
    target = {"folder": d, "image": d / "images/0001.exr", "mask": d / "mask.png"}[what]
    os.chmod(target, 0)
    env = dict(os.environ, PYTHONPATH=str(repo_root()))
    proc = subprocess.run(_as_nobody() + [sys.executable, "-m", "ist_addon", "inspect", str(d)],
                          capture_output=True, text=True, cwd=str(repo_root()), env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)
    assert "permission denied" in line and "not an OpenEXR file" not in line
    assert {"folder": "cannot open the capture folder", "image": "entry 1 (images/0001.exr)",
            "mask": "mask.png, mask"}[what] in line


# ---------------------------------------------------------------- item 5: containment

def _outside_png(d):
    write_oiio(d.parent / "outside.png", np.full((6, 8), 255, np.uint8))
    return d.parent / "outside.png"


def _mask_link(d):
    _capture(d, manifest_extra={"mask": "mask.png"})
    os.symlink(_outside_png(d), d / "mask.png")


def _mask_dotdot(d):
    _outside_png(d)
    _capture(d, manifest_extra={"mask": "../outside.png"})


def _mask_abs(d):
    _capture(d, manifest_extra={"mask": "/etc/passwd"})


def _diligent_mask_link(d):
    write_diligent(d)
    (d / "mask.png").unlink()
    os.symlink(_outside_png(d), d / "mask.png")


def _diligent_gt_link(d):
    write_diligent(d)
    (d / "Normal_gt.mat").unlink()
    os.symlink("/etc/passwd", d / "Normal_gt.mat")


def _lp_nul(d):
    _capture(d)
    (d / "capture.json").unlink()
    (d / "cap.lp").write_text("1\nimages/00\x0000.exr 0 0 1\n")


CONTAIN = {
    "mask_symlink_out": (_mask_link, ["capture.json, mask", "mask path \"mask.png\" escapes",
                                      "symbolic link"]),
    "mask_dotdot": (_mask_dotdot, ["capture.json, mask", "\"../outside.png\" escapes"]),
    "mask_absolute": (_mask_abs, ["capture.json, mask", "\"/etc/passwd\" escapes"]),
    "diligent_mask_symlink_out": (_diligent_mask_link, ["mask.png, mask", "escapes", "symbolic link"]),
    "diligent_gt_symlink_out": (_diligent_gt_link, ["Normal_gt.mat, normals_gt", "escapes"]),
    "lp_nul": (_lp_nul, ["cap.lp, entry 0", "NUL byte"]),
}


@pytest.mark.parametrize("case", sorted(CONTAIN))
def test_every_named_path_is_contained(tmp_path, case):
    build, fragments = CONTAIN[case]
    msg = _refusal(tmp_path, build)
    for frag in fragments:
        assert frag in msg, msg


# ---------------------------------------------------------------- item 6: numbers, geometry

NUMBERS = {
    "size_m_denormal": ({"manifest_extra": {"size_m": [1e-320, 0.06]}}, ["size_m [1e-320, 0.06]"]),
    "size_m_huge": ({"manifest_extra": {"size_m": [1e308, 0.06]}}, ["size_m [1e+308, 0.06]"]),
    "exposure_denormal": ({"entries": _entries(exposure=1e-320)}, ["entry 1", "exposure 1e-320"]),
    "exposure_huge": ({"entries": _entries(exposure=1e308)}, ["entry 1", "exposure 1e+308"]),
    "intensity_denormal": ({"entries": _entries(light_intensity=[1e-320] * 3)},
                           ["entry 1", "light_intensity [1e-320, 1e-320, 1e-320]"]),
    "intensity_huge": ({"entries": _entries(light_intensity=[1e308, 1, 1])},
                       ["entry 1", "light_intensity [1e+308, 1, 1]"]),
    "position_far": ({"entries": _entries(light={"position": [0, 0, 1e300]})},
                     ["entry 1", "light position", "more than 1e+06 m"]),
}


@pytest.mark.parametrize("case", sorted(NUMBERS))
def test_degenerate_numbers_are_refused(tmp_path, case):
    kw, fragments = NUMBERS[case]
    d = _capture(tmp_path / "cap", **kw)
    with pytest.raises(CaptureError) as ei:
        load_capture(d)
    for frag in ["capture.json"] + fragments:
        assert frag in str(ei.value), str(ei.value)


def test_a_light_at_zero_intensity_in_one_channel_is_kept(tmp_path):
    d = _capture(tmp_path / "cap", _entries(light_intensity=[1.0, 0.0, 1.0]))
    assert load_capture(d).entries[1].intensity.tolist() == [1.0, 0.0, 1.0]


def test_grazing_light_and_view_warn_once_naming_the_entries(tmp_path):
    es = default_entries()
    es[0]["view"] = {"direction": [0, 1, 0.015]}
    es[2]["light"] = {"direction": [1, 0, 0.01]}
    d = _capture(tmp_path / "cap", es)
    with pytest.warns(ISTWarning) as rec:
        load_capture(d)
    assert len(rec) == 1
    msg = str(rec[0].message)
    assert "entry 0 (images/0000.exr) view" in msg and "entry 2 (images/0002.exr) light" in msg
    assert "entry 1" not in msg and "grazing" in msg
    proc = run_inspect(d, "--no-pixels")
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: ")]
    assert len(warned) == 1 and "entry 2" in warned[0] and "Traceback" not in proc.stderr
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_capture(_capture(tmp_path / "fine"))        # nothing grazing: no warning


# ---------------------------------------------------------------- item 7: message size

def test_quote_caps_values_and_keeps_one_line():
    assert quote("rec709") == '"rec709"' and quote([0, 0, 0]) == "[0, 0, 0]"
    long = quote("y" * (1536 << 10))
    assert len(long) < 120 and "1572866 characters" in long
    assert "\n" not in quote("a\nb") and "\n" not in entry_label(3, "a\nb")
    deep = []
    for _ in range(5000):
        deep = [deep]
    assert "nested too deep" in quote(deep)
    assert entry_label(3, "images/0003.exr") == "entry 3 (images/0003.exr)"


def test_every_ist_error_is_cut():
    msg = str(ISTError("x: " + "z" * 2_000_000))
    assert len(msg) <= MESSAGE_LIMIT + 60 and "characters cut" in msg
    assert str(ISTError("short")) == "short"


def test_a_whole_document_is_never_echoed(tmp_path):
    d = _capture(tmp_path / "cap", manifest_extra={"format": "y" * (1536 << 10)})
    proc = run_inspect(d)
    assert proc.returncode == 2
    line = _one_line(proc)
    assert "unknown format" in line and len(line) < 400


# ---------------------------------------------------------------- item 1: memory bombs

def test_forged_header_is_refused_before_any_allocation(tmp_path):
    d = _bombs(tmp_path / "cap")
    assert all(p.stat().st_size < 500 for p in (d / "images").iterdir())
    for cmd in (["inspect", d], ["decompose", d, "-o", tmp_path / "t.ist", "--progress", "none"]):
        proc = _cli(*cmd)
        assert proc.returncode == 2, proc.stderr
        line = _one_line(proc)
        assert "entry 0 (images/0000.exr)" in line and "header declares 20000x20000" in line
    assert not (tmp_path / "t.ist").exists()


def test_decompose_refuses_a_run_that_cannot_fit(tmp_path):
    d = _bombs(tmp_path / "cap", pad=65536)          # plausible file sizes: only memory is left
    t0 = time.monotonic()
    proc = _cli("decompose", d, "-o", tmp_path / "t.ist", "--progress", "none")
    assert time.monotonic() - t0 < 60
    assert proc.returncode == 2, proc.stderr
    line = _one_line(proc)
    assert "needs about" in line and "GiB of memory but only" in line and "available" in line
    assert "smaller capture" in line
    assert not (tmp_path / "t.ist").exists()


def test_check_decompose_names_the_options_that_lower_it(tmp_path):
    cap = load_capture(_capture(tmp_path / "cap"))
    opts = Options(normals="on", grid="anisotropic").validate()
    with pytest.raises(budget.MemoryBudgetError) as ei:
        budget.check_decompose(cap, opts, available=50 << 20)
    msg = str(ei.value)
    assert str(cap.path) in msg and "48 texels x 3 images" in msg and "only 50 MiB" in msg
    assert "--normals off" in msg and "--grid isotropic" in msg
    budget.check_decompose(cap, Options().validate(), available=64 << 30)   # fits
    budget.check(10 ** 15, "x", "y", available=None) if budget.available_bytes() is None else None


def test_decompose_entry_checks_memory_too(tmp_path, monkeypatch):
    """The Blender job and Python callers go through decompose(): it refuses before work."""
    from ist_addon import decompose as dmod
    cap = load_capture(_capture(tmp_path / "cap"))
    monkeypatch.setattr(budget, "available_bytes", lambda: 1 << 20)
    monkeypatch.setattr(dmod, "factor", lambda *a, **k: pytest.fail("work started"))
    with pytest.raises(ISTError, match="needs about .* only 1 MiB is available"):
        dmod.decompose(cap, Options(terms=1))


def test_available_memory_is_known_on_linux():
    if not sys.platform.startswith("linux"):
        pytest.skip("Linux only")
    have = budget.available_bytes()
    assert have is not None and 16 << 20 < have < 1 << 50


def test_estimate_is_close_to_measured_peaks():
    """The calibration (budget.COEFF: ru_maxrss of decompose --terms 3 on synthetic
    captures, 2-core Linux): the estimate is above each measured peak and below 1.5x it."""
    class Cap:
        def __init__(self, side, n, distant=True):
            self.width = self.height = side
            self.n_images = n
            self.mask = np.ones((side, side), bool)
            self.planar, self.all_distant = True, distant
    measured = {   # (side, images, distant, normals, grid): MiB
        (128, 100, True, "off", "isotropic"): 818, (256, 100, True, "off", "isotropic"): 903,
        (192, 300, True, "off", "isotropic"): 965, (96, 80, False, "off", "isotropic"): 652,
        (64, 60, True, "on", "isotropic"): 677, (128, 100, True, "on", "isotropic"): 733,
        (64, 60, True, "off", "anisotropic"): 3184}
    for (side, n, distant, normals, grid), mib in measured.items():
        opts = Options(normals=normals, grid=grid).validate()
        est = budget.decompose_bytes(Cap(side, n, distant), opts, normals == "on",
                                     16 if grid == "anisotropic" else 100) / 2 ** 20
        assert mib <= est < 1.5 * mib, (side, n, normals, grid, est, mib)


def test_inspect_without_pixels_allocates_nothing_image_sized(tmp_path):
    """Point lights: the per-texel extremes are sampled row by row, never on the whole
    (H, W, 3) grid the header declares (2000 x 2000: 96 MB of float64 positions)."""
    import tracemalloc
    from ist_addon import inspect_cmd
    es = default_entries()
    for e in es:
        e["light"] = {"position": [0.05, 0.02, 0.3]}
    d = tmp_path / "cap"
    write_capture(d, entries=es, write_images=False)
    for e in es:
        _bomb(d / e["file"], 2000, 2000, pad=1024)
    cap = load_capture(d)
    tracemalloc.start()
    s = inspect_cmd.summarize(cap, pixels=False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert s["resolution"] == [2000, 2000] and "per_texel_theta_i_deg" in s
    assert peak < 30 << 20, peak
