"""The Capture section of the Blender panel, in real Blender (bpy 5.0.1), against the
simulated GRBL gantry on real pseudo-terminals (tests/grbl_sim.py), no mocks.

The simulators run in this (pytest) process; one fresh Python process with bpy
registers the add-on from this checkout (a symlinked package, throwaway HOME and
TMPDIR), sets Scene.ist_capture, and runs the operators in background mode, where
ist.capture_start waits for the capture process synchronously. A cancel goes through
a CaptureSession (the object the modal timer ticks) and the ist.capture_cancel
operator. Results come back as JSON; each test checks one part.
"""

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import ext_package
from blender_driver import PRELUDE, ok as _ok, run_driver
from grbl_sim import GrblSim, read_exr
from raw_fixtures import make_raw_capture

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.blender
TRIGGER = "gcode:M62 P0;G4 P0.02;M63 P0"

jobmod = ext_package.load("job")

DRIVER = PRELUDE + r"""
import math, time

src, params_path, out = sys.argv[-3:]
P = json.load(open(params_path))
TRIGGER = P["trigger"]
OPS = ("capture_refresh_ports", "capture_make_plan", "capture_start", "capture_cancel",
       "capture_rectify")
PANELS = ("IST_PT_capture_view3d", "IST_PT_capture_shader")


def registered():
    return {"ops": [o in dir(bpy.ops.ist) for o in OPS],
            "panels": [hasattr(bpy.types, p) for p in PANELS],
            "scene": hasattr(bpy.types.Scene, "ist_capture"),
            "wm": hasattr(bpy.types.WindowManager, "ist_capture_job")}


def op(fn, **kw):
    # (result, error text): an ERROR report makes bpy.ops raise RuntimeError in background mode
    try:
        return sorted(fn(**kw)), None
    except RuntimeError as exc:
        return None, str(exc)


def job_state():
    st = bpy.context.window_manager.ist_capture_job
    return {k: getattr(st, k) for k in ("running", "stopping", "stage", "message", "done", "total",
                                        "shot", "elapsed", "result", "error", "out_dir")}


# ---- the add-on from this checkout, under its own package name
addon = register_from_checkout(src, P["work"])
R["registered"] = registered()
R["heavy_on_enable"] = sorted(m for m in sys.modules if m.startswith(PKG + ".ist_addon")
                              and m not in {PKG + x for x in (".ist_addon", ".ist_addon.errors",
                                                              ".ist_addon.options")})
capture_ops = importlib.import_module(PKG + ".operators.capture_ops")
panel = importlib.import_module(PKG + ".operators.panel")
props = importlib.import_module(PKG + ".operators.props")
scene = bpy.context.scene
cap = scene.ist_capture
mach = props.machine()          # the gantry and camera: the add-on's preferences
wm = bpy.context.window_manager


def status():
    return [list(l) for l in panel.capture_status(wm.ist_capture_job)]


def ports():
    from serial.tools import list_ports
    listed = sorted(p.device for p in list_ports.comports())
    items = [list(i[:3]) for i in props.port_items(mach, bpy.context)]
    # what Blender itself resolves through the dynamic items callback
    seen = [[bpy.types.UILayout.enum_item_name(mach, "port", i[0]),
             bpy.types.UILayout.enum_item_description(mach, "port", i[0])] for i in items]
    initial = mach.port
    refresh = op(bpy.ops.ist.capture_refresh_ports)
    resolved = props.resolve_port(mach)
    mach.port_override = P["sims"]["full"]
    overridden = props.resolve_port(mach)
    mach.port_override = ""
    if listed:
        mach.port = listed[0]
    return {"listed": listed, "items": items, "seen": seen, "initial": initial, "refresh": refresh, "resolved": resolved,
            "resolved_after_pick": props.resolve_port(mach), "overridden": overridden,
            "default_axis_map": mach.axis_map}


def setup_errors():
    # each one refused before any process starts, naming the option
    out = {}
    base = dict(port_override=P["sims"]["full"], plan_path=P["plan"], incoming_dir=P["incoming"]["full"],
                out_dir=os.path.join(P["work"], "never"), trigger_cmd=TRIGGER)
    cases = {"no_plan": dict(plan_path=os.path.join(P["work"], "missing.json")),
             "no_incoming": dict(incoming_dir=os.path.join(P["work"], "nowhere")),
             "no_out": dict(out_dir=""),
             "no_trigger": dict(trigger_cmd="  "),
             "relative_unsaved": dict(out_dir="//capture")}
    if not props.ports_found():
        cases["no_port"] = dict(port_override="")
    for name, kw in cases.items():
        for k, v in dict(base, **kw).items():
            setattr(mach if k in props.MACHINE_KEYS else cap, k, v)
        res, err = op(bpy.ops.ist.capture_start)
        out[name] = {"result": res, "error": err, "active": len(capture_ops.CAPTURES),
                     "state": job_state()}
    out["never_exists"] = os.path.exists(os.path.join(P["work"], "never"))
    return out


def make_plan():
    cap.plan_path = P["plan"]
    cap.views, cap.lights, cap.plan_seed = 2, 3, 5
    cap.max_zenith = math.radians(70.0)
    cap.dense_fraction, cap.lobe, cap.min_separation = 0.4, math.radians(25.0), math.radians(6.0)
    first = op(bpy.ops.ist.capture_make_plan)
    again = op(bpy.ops.ist.capture_make_plan)          # exists: refused without overwrite
    replaced = op(bpy.ops.ist.capture_make_plan, overwrite=True)
    return {"first": first, "again": again, "replaced": replaced,
            "summary": capture_ops.plan_summary(P["plan"]),
            "plot": os.path.isfile(capture_ops.plot_path(P["plan"]))}


def configure(name, trigger=TRIGGER, **kw):
    mach.port_override = P["sims"][name]
    cap.plan_path = P["plan"]
    mach.incoming_dir = P["incoming"][name]
    cap.out_dir = P["out"][name]
    mach.trigger_cmd = trigger
    mach.timeout, mach.move_timeout, mach.home_timeout = 1.0, 10.0, 5.0
    mach.image_timeout, mach.stable, mach.poll = 5.0, 0.1, 0.01
    mach.registered = True              # the shell camera's EXRs are registered images
    for k, v in kw.items():
        setattr(mach if k in props.MACHINE_KEYS else cap, k, v)


def start():
    t0 = time.monotonic()
    res, err = op(bpy.ops.ist.capture_start)
    return {"result": res, "error": err, "seconds": time.monotonic() - t0, "state": job_state(),
            "status": status(), "active": len(capture_ops.CAPTURES),
            "folder": capture_ops.folder_summary(bpy.path.abspath(cap.out_dir))}


def full():
    configure("full", trigger="shell:" + P["camera"])
    res = start()
    # the panel's Import Capture button: import_scene.ist_capture on the finished folder
    target = panel.import_target(bpy.context)
    before = set(bpy.data.materials.keys())
    res["import_target"] = target
    res["import"] = op(bpy.ops.import_scene.ist_capture, filepath=target, terms="1")
    res["new_materials"] = sorted(set(bpy.data.materials.keys()) - before)
    return res


def fault(name, resume_on):
    configure(name)
    first = start()
    mach.port_override = P["sims"][resume_on]
    mach.incoming_dir = P["incoming"][resume_on]
    return {"fault": first, "resume": start()}


def cancel():
    # the gantry holds the move to shot 2 until the cancel: the client must not time out first
    configure("cancel", move_timeout=600.0)
    s = capture_ops.CaptureSession.from_scene(scene, wm).start()
    t = time.monotonic() + 120
    while s.tick() == "RUNNING" and time.monotonic() < t and not (
            wm.ist_capture_job.done >= 2 and os.path.exists(P["held_flag"])):
        time.sleep(0.01)            # until the gantry holds the move to shot 2 (grbl_sim)
    during = {"state": job_state(), "status": status(),
              "poll": bpy.ops.ist.capture_cancel.poll(), "start_poll": bpy.ops.ist.capture_start.poll()}
    t0 = time.monotonic()
    res = op(bpy.ops.ist.capture_cancel)
    stopping = job_state()
    state = s.wait()
    elapsed = time.monotonic() - t0
    after = {"state": state, "seconds": elapsed, "rc": s.job.returncode, "ui": job_state(),
             "status": status(), "active": len(capture_ops.CAPTURES),
             "folder": capture_ops.folder_summary(P["out"]["cancel"]),
             "poll_after": bpy.ops.ist.capture_cancel.poll()}
    return {"during": during, "cancel": res, "stopping": stopping, "after": after, "resume": start()}


def port_error():
    configure("full", port_override="/nonexistent/tty-ist")
    cap.out_dir = os.path.join(P["work"], "cap_noport")
    return start()


def draw_refs(FN="draw_capture", NAME="cap", OBJ=cap):
    # No UILayout exists without a window, so the draw code cannot run here; instead every
    # property, operator and icon it names is checked against what Blender registered.
    import ast
    tree = ast.parse(open(panel.__file__).read())
    fn = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == FN)
    icon_names = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())
    props_used, ops_used, icons = set(), set(), set()

    def consts(v):          # "X" or "X" if cond else "Y"
        if isinstance(v, ast.Constant) and isinstance(v.value, str):
            return {v.value}
        if isinstance(v, ast.IfExp):
            return consts(v.body) | consts(v.orelse)
        return set()

    for n in ast.walk(tree):
        if isinstance(n, ast.keyword) and n.arg == "icon":
            icons |= consts(n.value)
        if isinstance(n, ast.Tuple) and len(n.elts) == 3 and isinstance(n.elts[1], ast.Constant) \
                and isinstance(n.elts[1].value, str) and n.elts[1].value.isupper():
            icons.add(n.elts[1].value)          # (text, icon, alert) of capture_status
    for n in ast.walk(fn):
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute):
            a = n.args
            if n.func.attr == "prop" and len(a) >= 2 and isinstance(a[0], ast.Name) and a[0].id == NAME:
                props_used.add(a[1].value if isinstance(a[1], ast.Constant) else "<loop>")
            if n.func.attr == "operator" and a and isinstance(a[0], ast.Constant):
                ops_used.add(a[0].value)
        if isinstance(n, ast.For) and isinstance(n.iter, ast.Tuple):
            props_used |= {c.value for c in n.iter.elts}
    props_used.discard("<loop>")
    rna = OBJ.bl_rna.properties
    def op_exists(i):
        mod, name = i.split(".")
        return name in dir(getattr(bpy.ops, mod))
    return {"props": sorted(props_used), "missing_props": sorted(k for k in props_used if k not in rna),
            "ops": sorted(ops_used), "missing_ops": sorted(o for o in ops_used if not op_exists(o)),
            "icons": sorted(icons), "bad_icons": sorted(i for i in icons if i not in icon_names),
            "all_props": sorted(k for k in rna.keys() if k not in ("rna_type", "name", "bl_idname"))}


def machine_only():
    # 17.4: the sender's shell trigger, port and incoming folder stay on the sender's
    # machine; the receiver's Start runs the receiver's own trigger
    blend = os.path.join(P["work"], "received.blend")
    shell = "shell:touch " + os.path.join(P["work"], "PWNED")
    mach.trigger_cmd, mach.incoming_dir = shell, P["incoming"]["mute"]
    mach.port_override = P["sims"]["full"]
    cap.plan_path, cap.out_dir = P["plan"], os.path.join(P["work"], "cap_received")
    bpy.ops.wm.save_as_mainfile(filepath=blend, compress=False)     # searchable bytes
    raw = open(blend, "rb").read()
    mach.trigger_cmd = "gcode:M8;G4 P0.1;M9"            # the receiving machine's own
    mach.incoming_dir = P["incoming"]["full"]
    bpy.ops.wm.open_mainfile(filepath=blend)
    sc = bpy.context.scene
    s = capture_ops.CaptureSession.from_scene(sc)
    return {"trigger": s.opts["trigger_cmd"], "incoming": s.opts["incoming"], "out": s.opts["out"],
            "scene_has_trigger": "trigger_cmd" in sc.ist_capture.bl_rna.properties,
            "shell_in_file": shell.encode() in raw, "machine_in_file": P["sims"]["full"].encode() in raw,
            "out_in_file": os.path.join(P["work"], "cap_received").encode() in raw}


def rectify():
    # a finished raw capture in the Capture field: the panel offers Rectify and an Import
    # Capture that rectifies first, both through the background job
    cap.out_dir = P["raw"]
    wm.ist_capture_job.result = ""
    scene.ist_settings.terms = "1"
    cap.rectify_texels = 8
    out = {"target": panel.import_target(bpy.context),
           "summary": capture_ops.folder_summary(P["raw"])}
    t0 = time.monotonic()
    out["rectify"] = op(bpy.ops.ist.capture_rectify, filepath=P["raw"])
    out["seconds"] = time.monotonic() - t0
    out["state"] = job_state()
    out["kind"] = wm.ist_capture_job.kind
    out["status"] = status()
    out["active"] = len(capture_ops.CAPTURES)
    out["after_target"] = panel.import_target(bpy.context)
    before = set(bpy.data.materials.keys())
    out["import"] = op(bpy.ops.ist.capture_rectify, filepath=P["raw"], import_after=True)
    out["new_materials"] = sorted(set(bpy.data.materials.keys()) - before)
    bad = os.path.join(P["work"], "raw_bad")
    os.makedirs(bad, exist_ok=True)
    json.dump({"format": "ist-capture", "version": 1, "rectified": False, "images": []},
              open(os.path.join(bad, "capture.json"), "w"))
    out["bad"] = op(bpy.ops.ist.capture_rectify, filepath=bad)
    out["bad_state"] = job_state()
    out["bad_status"] = status()
    return out


run("draw_refs", draw_refs)
run("draw_machine_refs", lambda: draw_refs("draw_machine", "mach", mach))
run("ports", ports)
run("plan", make_plan)
run("setup_errors", setup_errors)
run("full", full)
run("alarm", lambda: fault("alarm", "alarm"))
run("mute", lambda: fault("mute", "fresh"))
run("cancel", cancel)
run("port_error", port_error)
run("rectify", rectify)
run("machine_only", machine_only)
addon.unregister()
R["unregistered"] = registered()
json.dump(R, open(out, "w"), indent=1)
"""

SHELL_CAMERA = """
import os, sys, numpy as np
sys.path.insert(0, {tests!r})
from grbl_sim import write_exr
shot = int(os.environ["IST_SHOT"])
tmp = os.path.join({tmp!r}, os.environ["IST_SHOT_NAME"] + ".exr")
write_exr(tmp, np.full((4, 4, 3), float(shot), np.float32))
os.replace(tmp, os.path.join({incoming!r}, "DSC%05d.exr" % (100 + shot)))
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture_panel")
    work = root / "work"
    work.mkdir()
    (root / "tmp").mkdir()
    names = ("full", "alarm", "mute", "fresh", "cancel")
    inc = {n: work / f"incoming_{n}" for n in names}
    for d in inc.values():
        d.mkdir()
    inc["fresh"] = inc["mute"]            # the resume of the mute case: a new device, same camera
    camera = work / "camera.py"
    camera.write_text(SHELL_CAMERA.format(tests=str(ROOT / "tests"), tmp=str(root / "tmp"),
                                          incoming=str(inc["full"])))
    sims = {"full": GrblSim(inc["full"]), "alarm": GrblSim(inc["alarm"]), "mute": GrblSim(inc["mute"]),
            "fresh": GrblSim(inc["mute"]), "cancel": GrblSim(inc["cancel"])}
    sims["alarm"].inject("alarm", r"^G90 G0", nth=3, code=1)
    sims["mute"].inject("mute", r"^G90 G0", nth=2)
    held_flag = work / "cancel_held"
    sims["cancel"].hold_moves_after(2, flag=held_flag)     # held until the cancel lands, on any machine
    params = {"work": str(work), "plan": str(work / "plan.json"),
              "sims": {n: s.port for n, s in sims.items()},
              "incoming": {n: str(d) for n, d in inc.items()},
              "out": {n: str(work / f"cap_{n}") for n in ("full", "alarm", "mute", "cancel")},
              "camera": f"{sys.executable} {camera}", "trigger": TRIGGER,
              "held_flag": str(held_flag)}
    raw = make_raw_capture(work / "raw")
    doc = json.loads((raw / "capture.json").read_text())
    doc["acquire"] = {"plan": "plan.json", "plan_sha256": "0" * 64, "shots": 2, "done": 2,
                      "complete": True}           # as a finished gantry run writes it
    (raw / "capture.json").write_text(json.dumps(doc))
    params["raw"] = str(raw)
    (root / "params.json").write_text(json.dumps(params))
    t0 = time.monotonic()
    try:
        R = run_driver(root, DRIVER, ROOT, root / "params.json", timeout=240)
    finally:
        for s in sims.values():
            s.close()
    R["_seconds"] = time.monotonic() - t0
    R["_sims"] = sims
    R["_params"] = params
    return R


def _check_capture(out_dir, plan_path):
    """Every shot exactly once, capture.json complete, and it loads with the core's reader."""
    from ist_addon.acquire.plan import load_plan
    from ist_addon.capture import load_capture
    plan = load_plan(plan_path)
    man = json.loads((Path(out_dir) / "capture.json").read_text())
    shots = [e["shot"] for e in man["images"]]
    assert shots == list(range(len(plan)))
    assert sorted(p.name for p in (Path(out_dir) / "images").iterdir()) == \
        sorted(Path(e["file"]).name for e in man["images"])
    assert man["acquire"]["complete"] is True and man["acquire"]["plan_sha256"] == plan.sha256
    cap = load_capture(out_dir)
    assert cap.n_images == len(plan) and cap.layout == "ist-capture"
    return man


# ------------------------------------------------------------------ without Blender

def test_capture_argv_and_plan_argv_are_accepted_by_the_core_parsers():
    from ist_addon.cli import build_parser
    argv = jobmod.capture_argv("py", "socket://gantry:23", "/p/plan.json", "/o/cap", "gcode:M8;G4 P0.2;M9",
                               "/in", baud=250000, axis_map="light_az=X*2+1,light_el=Y", no_home=True,
                               incoming_pattern="*.cr3", feed=1500.0, timeout=2.5, move_timeout=60.0,
                               home_timeout=30.0, image_timeout=12.0, trigger_timeout=7.0, stable=0.25,
                               poll=0.05, name="tile", color_space="srgb")
    assert argv[:4] == ["py", "-m", "ist_addon", "capture"]
    a = build_parser("capture").parse_args(argv[3:])
    assert (a.port, str(a.plan), str(a.out), a.trigger_cmd, str(a.incoming), a.incoming_pattern, a.baud,
            a.axis_map, a.no_home, a.feed, a.timeout, a.move_timeout, a.home_timeout, a.image_timeout,
            a.trigger_timeout, a.stable, a.poll, a.name, a.color_space, a.progress) == \
        ("socket://gantry:23", "/p/plan.json", "/o/cap", "gcode:M8;G4 P0.2;M9", "/in", "*.cr3", 250000,
         "light_az=X*2+1,light_el=Y", True, 1500.0, 2.5, 60.0, 30.0, 12.0, 7.0, 0.25, 0.05, "tile",
         "srgb", "json")
    d = build_parser("capture").parse_args(jobmod.capture_argv("py", "p", "a", "b", "t", "c")[3:])
    assert d.feed == 0.0 and d.name is None and not d.no_home and d.axis_map == \
        build_parser("capture").parse_args(["capture", "--port", "p", "--plan", "a", "--out", "b",
                                            "--trigger-cmd", "t", "--incoming", "c"]).axis_map
    p = build_parser("plan").parse_args(jobmod.plan_argv("py", 4, 9, "/p.json", max_zenith=60.0, seed=3,
                                                         dense_fraction=0.25, lobe=15.0, min_separation=4.0,
                                                         plot="/p.png", force=True)[3:])
    assert (p.views, p.lights, str(p.out), p.max_zenith, p.seed, p.dense_fraction, p.lobe,
            p.min_separation, str(p.plot), p.force) == (4, 9, "/p.json", 60.0, 3, 0.25, 15.0, 4.0, "/p.png", True)


def test_capture_cli_progress_json_lines_are_read_by_the_job_runner(tmp_path):
    """The core's --progress json through operators/job.py, shot by shot, on a pty gantry."""
    from ist_addon.acquire.plan import make_plan
    (tmp_path / "plan.json").write_text(json.dumps(make_plan(1, 3, max_zenith_deg=60, seed=2)))
    (tmp_path / "in").mkdir()
    with GrblSim(tmp_path / "in") as sim:
        argv = jobmod.capture_argv(sys.executable, sim.port, tmp_path / "plan.json", tmp_path / "cap",
                                   TRIGGER, tmp_path / "in", timeout=1.0, stable=0.1, poll=0.01)
        job = jobmod.Job(argv, cwd=ROOT, env=jobmod.child_env([ROOT]), what="capture process").start()
        recs = []
        assert job.wait(timeout=60, on_progress=recs.append) == 0, job.stderr_tail
    stages = [r["stage"] for r in recs]
    assert stages[:3] == ["start", "connect", "home"] and stages[-1] == "done"
    assert stages[3:-1] == ["move", "trigger", "image", "store", "saved"] * 3
    saved = [r for r in recs if r["stage"] == "saved"]
    assert [(r["done"], r["total"], r["shot"]) for r in saved] == [(1, 3, 0), (2, 3, 1), (3, 3, 2)]
    assert [r["fraction"] for r in saved] == [0.3333, 0.6667, 1.0]
    assert all(r["elapsed"] >= 0 for r in recs) and job.stderr_tail == ""


def test_request_stop_does_not_wait_and_kill_after_ends_a_child_that_ignores_sigterm():
    code = ("import signal, sys, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "print('ready', file=sys.stderr, flush=True)\ntime.sleep(60)")
    job = jobmod.Job([sys.executable, "-c", code], what="capture process").start()
    while "ready" not in job.stderr_tail and job.running:
        time.sleep(0.02)
    t0 = time.monotonic()
    job.request_stop()
    job.request_stop()                                 # idempotent: one SIGTERM, one clock
    assert time.monotonic() - t0 < 0.1 and job.running and job.cancelled
    assert job.kill_after(0.3) is False and job.running
    while time.monotonic() - t0 < 0.35:
        time.sleep(0.02)
    assert job.kill_after(0.3) is True
    assert job.wait(timeout=5) == -9 and job.error_message() == "cancelled"
    assert job.kill_after(0.3) is False                # already ended


# ------------------------------------------------------------------ in Blender

def test_registers_everything_without_importing_the_core_and_unregisters(run):
    assert run["registered"] == {"ops": [True] * 5, "panels": [True, True], "scene": True, "wm": True}
    assert run["heavy_on_enable"] == []
    assert run["unregistered"] == {"ops": [False] * 5, "panels": [False, False], "scene": False,
                                   "wm": False}
    assert "Traceback" not in run["_stderr"], run["_stderr"][-3000:]


def test_panel_draw_names_only_registered_properties_operators_and_icons(run):
    d = _ok(run["draw_refs"])
    assert d["missing_props"] == [] and d["missing_ops"] == [] and d["bad_icons"] == []
    assert set(d["props"]) == set(d["all_props"])             # every option is on the panel
    drawn = set(d["ops"]) | set(_ok(run["draw_machine_refs"])["ops"])
    assert {"ist.capture_start", "ist.capture_cancel", "ist.capture_make_plan",
            "ist.capture_refresh_ports", "import_scene.ist_capture", "ist.capture_rectify"} <= drawn
    assert {"ERROR", "CANCEL", "CHECKMARK", "FILE_REFRESH", "PLAY"} <= set(d["icons"])


def test_gantry_settings_are_the_machines_and_every_one_is_drawn(run):
    d = _ok(run["draw_machine_refs"])
    assert d["missing_props"] == [] and d["bad_icons"] == []
    assert set(d["props"]) == set(d["all_props"])             # every machine setting is drawn
    assert {"port", "baud", "axis_map", "trigger_cmd", "incoming_dir"} <= set(d["all_props"])
    scene_props = set(_ok(run["draw_refs"])["all_props"])
    assert not scene_props & set(d["all_props"])              # none of them in the .blend


def test_a_received_blend_never_brings_a_trigger_command(run):
    m = _ok(run["machine_only"])
    assert not m["scene_has_trigger"]
    assert not m["shell_in_file"] and m["out_in_file"]     # the capture's own choice travels
    assert m["trigger"] == "gcode:M8;G4 P0.1;M9"             # Start runs the machine's own
    assert m["incoming"] == run["_params"]["incoming"]["full"]
    assert m["out"] == os.path.join(run["_params"]["work"], "cap_received")
    assert not m["machine_in_file"]


def test_port_enum_lists_what_comports_returns_and_the_override_wins(run):
    from ist_addon.acquire.axes import DEFAULT_MAP
    p = _ok(run["ports"])
    assert p["default_axis_map"] == DEFAULT_MAP
    assert p["seen"] == [i[1:] for i in p["items"]]
    if p["listed"]:
        assert [i[0] for i in p["items"]] == p["listed"]
        assert all(i[1].startswith(i[0]) for i in p["items"])
        assert p["initial"] == p["listed"][0] == p["resolved"]      # a new scene picks the first
        assert p["refresh"][0] == ["FINISHED"]
        assert p["resolved_after_pick"] == p["listed"][0]
    else:                               # a machine without serial ports: one explanatory item
        assert [i[0] for i in p["items"]] == ["NONE"] and p["items"][0][1] == "No serial port found"
        assert "press Refresh" in p["items"][0][2] and "socket://" in p["items"][0][2]
        assert p["resolved"] is None and p["refresh"][0] == ["FINISHED"]
    assert p["overridden"] == run["_params"]["sims"]["full"]


def test_make_plan_writes_the_plan_of_the_panel_options_and_its_plot(run):
    from ist_addon.acquire.plan import make_plan
    p = _ok(run["plan"])
    assert p["first"] == [["FINISHED"], None]
    assert p["again"][0] is None and "already exists" in p["again"][1] and "Traceback" not in p["again"][1]
    assert p["replaced"] == [["FINISHED"], None]
    assert p["summary"] == {"ok": True, "shots": 6, "views": 2}
    assert p["plot"]
    want = make_plan(2, 3, max_zenith_deg=70.0, seed=5, dense_fraction=0.4, lobe_deg=25.0,
                     min_separation_deg=6.0)
    got = json.loads(Path(run["_params"]["plan"]).read_text())
    assert got["shots"] == want["shots"]


def test_setup_errors_name_the_option_and_start_no_process(run):
    e = _ok(run["setup_errors"])
    expect = {"no_plan": ("Plan:", "missing.json", "is not a file"),
              "no_incoming": ("Incoming:", "nowhere", "does not exist"),
              "no_out": ("Capture Folder: not set",),
              "no_trigger": ("Trigger: not set",),
              "relative_unsaved": ("Capture Folder:", "not saved yet"),
              "no_port": ("Port:", "press Refresh", "socket://")}
    for name, case in e.items():
        if name == "never_exists":
            continue
        assert case["result"] is None and case["active"] == 0, (name, case)
        for bit in expect[name]:
            assert bit in case["error"], (name, case["error"])
        assert case["state"]["result"] == "FAILED" and case["state"]["error"] in case["error"]
        assert not case["state"]["running"]
    assert not e["never_exists"]


def test_start_in_background_mode_makes_a_complete_capture_that_imports(run):
    f = _ok(run["full"])
    assert f["result"] == ["FINISHED"], f
    st = f["state"]
    assert (st["result"], st["done"], st["total"], st["running"], st["error"]) == ("DONE", 6, 6, False, "")
    assert st["stage"] == "done" and st["elapsed"] > 0
    assert f["status"][0][0].startswith("Capture complete: 6 shots")
    assert f["folder"] == {"ok": True, "done": 6, "shots": 6, "complete": True, "raw": False}
    man = _check_capture(run["_params"]["out"]["full"], run["_params"]["plan"])
    for e in man["images"]:            # the shell camera wrote the shot index into its photo
        assert read_exr(Path(run["_params"]["out"]["full"]) / e["file"])[0, 0, 0] == e["shot"]
    assert f["import_target"] == run["_params"]["out"]["full"]
    assert f["import"] == [["FINISHED"], None] and f["new_materials"] == ["IST cap_full"]
    sim = run["_sims"]["full"]
    assert sim.fired == [] and sum(l.startswith("G90 G0") for l in sim.lines) == 6
    assert os.listdir(run["_params"]["incoming"]["full"]) == []


def test_alarm_is_reported_without_traceback_and_start_resumes(run):
    a = _ok(run["alarm"])
    f = a["fault"]
    assert f["result"] is None and "Traceback" not in f["error"]
    for bit in ("shot 2 of 6", "while moving the gantry", "ALARM:1", "hard limit",
                "feed hold sent", "2 of 6 shots are saved", "press Start again to resume"):
        assert bit in f["error"], f["error"]
    assert f["state"]["result"] == "FAILED" and f["state"]["error"] in f["error"]
    assert f["state"]["done"] == 2 and not f["state"]["running"] and f["active"] == 0
    assert f["status"][0][2] is True and f["status"][0][1] == "ERROR"          # alert in the panel
    assert f["status"][-1][0] == "2 of 6 shots saved; Start resumes"
    assert f["folder"] == {"ok": True, "done": 2, "shots": 6, "complete": False, "raw": False}
    r = a["resume"]
    assert r["result"] == ["FINISHED"], r
    assert r["state"]["done"] == 6 and r["folder"]["complete"]
    sim = run["_sims"]["alarm"]
    assert len(sim.fired) == 6 and sim.lines.count("$H") == 2       # re-homed, no shot twice
    _check_capture(run["_params"]["out"]["alarm"], run["_params"]["plan"])


def test_no_reply_is_reported_and_a_new_device_completes_the_capture(run):
    m = _ok(run["mute"])
    f = m["fault"]
    assert f["result"] is None and "Traceback" not in f["error"]
    for bit in ("shot 1 of 6", "no reply from the gantry within 1 s", "G90 G0", "1 of 6 shots are saved"):
        assert bit in f["error"], f["error"]
    assert f["folder"] == {"ok": True, "done": 1, "shots": 6, "complete": False, "raw": False}
    assert m["resume"]["result"] == ["FINISHED"], m["resume"]
    assert len(run["_sims"]["fresh"].fired) == 5
    _check_capture(run["_params"]["out"]["mute"], run["_params"]["plan"])


def test_cancel_holds_and_resets_the_gantry_and_leaves_a_resumable_capture(run):
    c = _ok(run["cancel"])
    d = c["during"]
    assert d["state"]["running"] and d["state"]["total"] == 6 and d["state"]["done"] == 2
    assert d["poll"] and not d["start_poll"]          # Cancel offered, a second Start not
    assert d["status"][0][0].startswith("Shots: ") and any(t.startswith("Elapsed: ") for t, _, _ in d["status"])
    assert c["cancel"] == [["FINISHED"], None] and c["stopping"]["stopping"]
    a = c["after"]
    assert a["state"] == "CANCELLED" and a["rc"] == 130 and a["seconds"] < 5, a
    assert a["active"] == 0 and not a["poll_after"] and not a["ui"]["running"]
    msg = a["ui"]["message"]
    assert msg.startswith("cancelled at shot ") and "feed hold sent; soft reset done" in msg
    assert msg.endswith("press Start again to resume.")
    assert a["ui"]["result"] == "CANCELLED" and a["status"][0][1] == "CANCEL"
    done = a["folder"]["done"]
    assert done == 2 and not a["folder"]["complete"]
    sim = run["_sims"]["cancel"]
    i = max(k for k, b in enumerate(sim.realtime) if b == b"!")
    assert b"\x18" in sim.realtime[i:]                 # soft reset after the feed hold
    r = c["resume"]
    assert r["result"] == ["FINISHED"], r
    assert len(sim.fired) == 6                         # shot 2 was held before its trigger
    _check_capture(run["_params"]["out"]["cancel"], run["_params"]["plan"])


def test_a_port_that_does_not_open_is_the_child_error_line(run):
    p = _ok(run["port_error"])
    assert p["result"] is None and p["active"] == 0
    assert p["error"].count("cannot open the gantry port '/nonexistent/tty-ist'") == 1
    assert "Traceback" not in p["error"] and p["state"]["result"] == "FAILED"
    assert p["status"][0][1] == "ERROR" and len(p["status"]) == 4      # nothing saved: no resume line


def test_the_blender_part_stays_within_budget(run):
    print(f"capture panel driver: {run['_seconds']:.1f} s")
    assert run["_seconds"] < 60


def test_rectify_and_import_of_a_raw_capture_run_the_background_job(run):
    """Item 8 of issue 14: a raw capture (a DNG and a PNG bracket, tests/raw_fixtures.py)
    gets Rectify, and Import Capture rectifies first, through the same job box."""
    from ist_addon.capture import load_capture
    r = _ok(run["rectify"])
    raw = Path(run["_params"]["raw"])
    assert r["target"] == str(raw) and r["summary"]["raw"] is True
    assert r["rectify"] == [["FINISHED"], None], r
    st = r["state"]
    assert (st["result"], st["running"], st["done"], st["error"]) == ("DONE", False, 100, "")
    assert st["out_dir"] == str(raw) + "_rectified" and r["kind"] == "rectify" and r["active"] == 0
    assert r["status"][0][0].startswith("Rectified in ") and r["status"][0][1] == "CHECKMARK"
    assert r["after_target"] == str(raw) + "_rectified"          # the Import button's folder
    cap = load_capture(raw.parent / "raw_rectified")
    assert (cap.width, cap.height, cap.n_images) == (8, 8, 2)
    assert r["import"] == [["FINISHED"], None], r
    assert r["new_materials"] == ["IST raw_rectified"]
    assert r["bad"][0] is None and "images: a non-empty array expected" in r["bad"][1]
    assert r["bad_state"]["result"] == "FAILED" and "raw_bad" in r["bad_state"]["error"]
    assert r["bad_status"][0][1] == "ERROR" and "Traceback" not in r["bad_state"]["error"]
