"""Import operators: a capture (decomposed in a background process) or an existing .ist.

DecomposeSession is the Blender side of one job: it starts the core, turns progress
records into the window manager's UI state, and on success moves the .ist next to the
.blend (or the capture) and builds the material. The modal operator ticks it on a
timer; in background mode (-b, the bpy module) the operator waits for it instead.
"""

import importlib.util
import os
import shutil
import sys
import tempfile
import time

import bpy
from bpy.props import BoolProperty, StringProperty

from . import job as jobmod
from .props import DECOMPOSE_KEYS, SETTINGS_KEYS, decompose_props

# Sessions whose process may still run (the Cancel button and unregister() use it).
ACTIVE = []
# (capture, decompose options) -> the .ist kept by the last finished run (for redo).
LAST_TREE = {}
# Datablock collections an import may add to; compared before/after to roll back.
TOUCHED = ("objects", "meshes", "materials", "images", "node_groups", "lights")


# ------------------------------------------------------------------ helpers

def extension_dir():
    """The extension folder (holds ist_addon/, node_groups/, operators/)."""
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def core_python_paths():
    """sys.path entries the core needs in the child: the extension folder, the
    extension wheels' site-packages and the folder holding Blender's OpenImageIO."""
    paths = [extension_dir()]
    ver = "python{}.{}".format(*sys.version_info[:2])
    site = bpy.utils.user_resource("EXTENSIONS", path=os.path.join(".local", "lib", ver, "site-packages"))
    if os.path.isdir(site):
        paths.append(site)
    bpy.utils.expose_bundled_modules()      # bpy module: adds Blender's own site-packages
    spec = importlib.util.find_spec("OpenImageIO")
    if spec is not None:
        where = list(spec.submodule_search_locations or []) or [spec.origin]
        if where and where[0]:
            paths.append(os.path.dirname(os.path.abspath(where[0])))
    return paths


def core_command(capture, out, opts):
    """(argv, cwd, env) for the core's decompose command under Blender's Python."""
    # options missing from opts take the core's defaults (decompose_argv's)
    argv = jobmod.decompose_argv(sys.executable, capture, out,
                                 **{k: opts[k] for k in DECOMPOSE_KEYS if k in opts})
    return argv, extension_dir(), jobmod.child_env(core_python_paths())


def capture_name(path):
    p = os.path.abspath(path)
    if os.path.isfile(p):
        stem = os.path.splitext(os.path.basename(p))[0]
        return os.path.basename(os.path.dirname(p)) if stem == "capture" else stem
    return os.path.basename(p.rstrip(os.sep)) or "capture"


def _unique(folder, stem, ext):
    cand = os.path.join(folder, stem + ext)
    i = 1
    while os.path.exists(cand):
        cand = os.path.join(folder, f"{stem}.{i:03d}{ext}")
        i += 1
    return cand


def snapshot():
    return {k: {id_.as_pointer() for id_ in getattr(bpy.data, k)} for k in TOUCHED}


def rollback(before):
    """Remove every datablock added since `before` (objects first)."""
    for k in TOUCHED:
        coll = getattr(bpy.data, k)
        for id_ in [i for i in coll if i.as_pointer() not in before[k]]:
            coll.remove(id_)


def tree_folder(path):
    """A .ist folder from a path to the folder itself or its tree.json."""
    p = bpy.path.abspath(path).rstrip("/\\") or path
    if os.path.basename(p) == "tree.json":
        return os.path.dirname(p)
    return p


def build_result(context, tree, tree_path, name, settings):
    """Material (and a plane unless a mesh is selected) for `tree`; rolls back on error.

    Returns (material, object, info). Images: packed, or EXR in <blend dir>/textures.
    """
    from ..node_groups.build import build_material, build_plane, ensure_key_light

    before = snapshot()
    try:
        pack = settings["pack_images"]
        image_dir = None
        info = []
        if not pack:
            if bpy.data.filepath:
                image_dir = os.path.join(os.path.dirname(bpy.data.filepath), "textures")
            else:
                pack = True
                info.append("the .blend is unsaved: textures packed")
        light = ensure_key_light(context.scene)
        mat = build_material(tree, f"IST {name}", image_dir=image_dir, pack=pack, light=light)
        mat["ist_tree"] = tree_path
        obj = context.active_object if settings["use_selected"] else None
        if obj is not None and obj.type == "MESH" and obj.select_get():
            if obj.data.materials:
                obj.data.materials[0] = mat
            else:
                obj.data.materials.append(mat)
        else:
            if settings["size_m"] > 0:
                H, W = tree.weights.shape[1:3]
                tree.size_m = (settings["size_m"], settings["size_m"] * H / W)
            obj = build_plane(tree, f"IST {name}", material=mat, scene=context.scene)
            for o in context.view_layer.objects:
                o.select_set(False)
            obj.select_set(True)
            context.view_layer.objects.active = obj
        return mat, obj, info
    except BaseException:
        rollback(before)
        raise


def load_and_build(context, tree_path, name, settings):
    """Read a .ist folder and build it; ISTError/NodeBuildError pass to the caller."""
    from .coverage import expose_bundled
    expose_bundled()
    from ..ist_addon.istfile import load_tree
    tree = load_tree(tree_path)
    return build_result(context, tree, tree_path, name, settings)


def run_key(capture, settings):
    return (os.path.abspath(bpy.path.abspath(capture)),) + tuple(settings.get(k) for k in DECOMPOSE_KEYS)


def user_error(exc):
    """Message for a user-facing exception (project errors: their text as is)."""
    from ..ist_addon.errors import ISTError
    from ..node_groups.leaves import NodeBuildError
    if isinstance(exc, (ISTError, NodeBuildError)):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


# ------------------------------------------------------------------ session

class DecomposeSession:
    """One decomposition: start(), tick() until not 'RUNNING', finish(context)."""

    def __init__(self, capture, settings, wm=None):
        self.capture = os.path.abspath(bpy.path.abspath(capture))
        self.settings = dict(settings)
        self.name = capture_name(self.capture)
        self.wm = wm
        self.job = None
        self.workdir = None
        self.records = 0
        self.dest = None                    # the kept .ist, once moved
        self.messages = []                  # (level, text) for the operator to report

    def start(self):
        if not os.path.exists(self.capture):
            raise FileNotFoundError(f"{self.capture}: capture not found")
        self.workdir = tempfile.mkdtemp(prefix="ist-job-")
        self.out = os.path.join(self.workdir, self.name + ".ist")
        try:
            argv, cwd, env = core_command(self.capture, self.out, self.settings)
            self.job = jobmod.Job(argv, cwd=cwd, env=env)
            self.job.start()
        except BaseException:               # nothing left behind in TMPDIR
            self.cleanup()
            raise
        ACTIVE.append(self)
        self._ui(running=True, progress=0.0, stage="starting", message="", objective="")
        return self

    def _ui(self, **kw):
        st = getattr(self.wm, "ist_job", None) if self.wm is not None else None
        if st is None:
            return
        for k, v in kw.items():
            setattr(st, k, v)

    def _progress(self, rec):
        self.records += 1
        frac = rec.get("fraction")
        obj = rec.get("objective")
        kw = {"stage": str(rec.get("stage", "")), "message": str(rec.get("message", ""))[:200]}
        if frac is not None:
            kw["progress"] = 100.0 * float(frac)
        if obj is not None:
            kw["objective"] = f"{float(obj):.6g}"
        self._ui(**kw)

    @property
    def fraction(self):
        st = getattr(self.wm, "ist_job", None) if self.wm is not None else None
        return st.progress / 100.0 if st is not None else 0.0

    def tick(self):
        """Read progress; 'RUNNING', or 'DONE' / 'FAILED' / 'CANCELLED' once ended."""
        for rec in self.job.poll():
            self._progress(rec)
        if self.job.running:
            return "RUNNING"
        self.job.wait()                     # drain the reader threads
        for rec in self.job.poll():
            self._progress(rec)
        if self.job.cancelled:
            return "CANCELLED"
        return "DONE" if self.job.returncode == 0 and os.path.isdir(self.out) else "FAILED"

    def wait(self):
        self.job.wait(on_progress=self._progress)
        return self.tick()

    def cancel(self, timeout=1.0):
        if self.job is not None:
            self.job.cancel(timeout)
        self.end()

    def failure_text(self):
        j = self.job
        msg = j.error_message()
        if j.returncode != 0 and not any(l.startswith("error:") for l in j.stderr_tail.splitlines()):
            where = f" during {j.last['stage']} ({j.last.get('message', '')})" if j.last else ""
            # A Python traceback ends with the error; faulthandler starts with the crash site.
            lines = j.fatal_lines or j.stderr_tail.splitlines()[-6:]
            tail = "\n".join(l if len(l) <= 160 else l[:157] + "..." for l in lines)
            msg = (f"decomposition process {jobmod.describe_exit(j.returncode)}{where}"
                   + (f"; last stderr: {tail}" if tail else "; no stderr output"))
        elif j.returncode == 0:
            msg = f"decomposition finished but wrote no tree at {self.out}"
        return msg

    def finish(self, context):
        """Move the .ist beside the .blend (or the capture) and build; returns the state."""
        try:
            cap_dir = self.capture if os.path.isdir(self.capture) else os.path.dirname(self.capture)
            dest_dir = (os.path.dirname(bpy.data.filepath) if bpy.data.filepath
                        else os.path.dirname(cap_dir.rstrip(os.sep)))
            dest = _unique(dest_dir, self.name, ".ist")
            try:
                shutil.move(self.out, dest)
            except OSError as exc:
                dest = self.out
                self.workdir = None         # keep it: the material's images may point there
                self.messages.append(("WARNING", f"could not move the tree beside the .blend ({exc}); kept at {dest}"))
            self.dest = dest
            mat, obj, info = load_and_build(context, dest, self.name, self.settings)
            LAST_TREE[run_key(self.capture, self.settings)] = dest
            for i in info:
                self.messages.append(("INFO", i))
            self.messages.append(("INFO", f"{mat.name} on {obj.name}; tree saved at {dest}"))
            return mat, obj
        finally:
            self.end()

    def end(self):
        self._ui(running=False)
        self.cleanup()
        if self in ACTIVE:
            ACTIVE.remove(self)

    def cleanup(self):
        if self.workdir and os.path.isdir(self.workdir):
            shutil.rmtree(self.workdir, ignore_errors=True)
        self.workdir = None


def cancel_all(timeout=1.0):
    for s in list(ACTIVE):
        s.cancel(timeout)


# ------------------------------------------------------------------ operators

def _settings_of(op):
    return {k: getattr(op, k) for k in SETTINGS_KEYS}


class IST_OT_import_capture(bpy.types.Operator):
    """Decompose a measured-appearance capture into a shade-tree material (in a background process)"""
    bl_idname = "import_scene.ist_capture"
    bl_label = "Import Measured Appearance"
    bl_options = {"REGISTER", "UNDO"}

    __annotations__ = dict(
        filepath=StringProperty(name="File Path", subtype="FILE_PATH",
                                description="capture.json of an ist-capture folder (or the folder)"),
        filter_glob=StringProperty(default="*.json;*.lp", options={"HIDDEN"}),
        **decompose_props())

    _session = None
    _timer = None

    def invoke(self, context, event):
        if self.properties.is_property_set("filepath") and self.filepath:
            return self.execute(context)    # dropped on the viewport, or the panel's button
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        if ACTIVE:
            self.report({"ERROR"}, "a decomposition is already running")
            return {"CANCELLED"}
        if not self.filepath:
            self.report({"ERROR"}, "no capture chosen")
            return {"CANCELLED"}
        if self.levels == "tabular":
            self.report({"ERROR"}, "Blender cannot build nodes for the tabular level: choose 2D "
                                   "or 1D (or run `python -m ist_addon decompose` for a tabular .ist)")
            return {"CANCELLED"}
        wm = context.window_manager
        if self.options.is_repeat:
            # Redo panel: rebuild from the tree of the same run, never decompose again.
            tree = LAST_TREE.get(run_key(self.filepath, _settings_of(self)))
            if tree and os.path.isdir(tree):
                return self._rebuild(context, tree)
            if not bpy.app.background:
                self.report({"ERROR"}, "decomposition options cannot be redone here: "
                                       "press Decompose again")
                return {"CANCELLED"}
        try:
            self._session = DecomposeSession(self.filepath, _settings_of(self), wm).start()
        except (OSError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if bpy.app.background or context.window is None:
            try:
                state = self._session.wait()
            except BaseException:           # Ctrl+C in `blender -b`: do not orphan the child
                self._session.cancel()
                raise
            return self._end(context, state)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def _rebuild(self, context, tree):
        try:
            mat, obj, info = load_and_build(context, tree, capture_name(bpy.path.abspath(self.filepath)),
                                            _settings_of(self))
        except Exception as exc:            # noqa: BLE001 (reported, not a traceback)
            self.report({"ERROR"}, user_error(exc))
            return {"CANCELLED"}
        for i in info:
            self.report({"INFO"}, i)
        self.report({"INFO"}, f"{mat.name} on {obj.name} (tree {tree})")
        return {"FINISHED"}

    def modal(self, context, event):
        s = self._session
        if event.type == "ESC" and event.value == "PRESS":
            s.cancel()
            return self._end(context, "CANCELLED")
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        state = s.tick()
        context.window_manager.progress_update(s.fraction * 100.0)
        if context.workspace is not None:
            st = context.window_manager.ist_job
            context.workspace.status_text_set(
                f"IST decompose: {st.progress:.0f}% {st.stage} {st.message}  (Esc to cancel)")
        _redraw(context)
        if state == "RUNNING":
            return {"RUNNING_MODAL"}
        return self._end(context, state)

    def cancel(self, context):
        # Blender aborts the modal (file load, window closed): stop the process too.
        if self._session is not None:
            self._session.cancel()
        self._stop_ui(context)

    def _stop_ui(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
            wm.progress_end()
            if context.workspace is not None:
                context.workspace.status_text_set(None)
            _redraw(context)

    def _end(self, context, state):
        self._stop_ui(context)
        s = self._session
        if state == "CANCELLED":
            s.end()
            self.report({"WARNING"}, "decomposition cancelled; nothing was added")
            return {"CANCELLED"}
        if state == "FAILED":
            msg = s.failure_text()
            s.end()
            self.report({"ERROR"}, msg)
            return {"CANCELLED"}
        try:
            s.finish(context)
        except Exception as exc:            # noqa: BLE001 (reported, not a traceback)
            kept = f" (the tree is kept at {s.dest})" if s.dest and os.path.isdir(s.dest) else ""
            self.report({"ERROR"}, user_error(exc) + kept)
            return {"CANCELLED"}
        for level, text in s.messages:
            self.report({level}, text)
        return {"FINISHED"}


class IST_OT_import_tree(bpy.types.Operator):
    """Build a shade-tree material from an existing .ist folder (no decomposition)"""
    bl_idname = "import_scene.ist"
    bl_label = "Import Inverse Shade Tree"
    bl_options = {"REGISTER", "UNDO"}

    _opts = decompose_props()
    __annotations__ = dict(
        filepath=StringProperty(name="File Path", subtype="FILE_PATH",
                                description="A .ist folder or its tree.json"),
        filter_glob=StringProperty(default="tree.json", options={"HIDDEN"}),
        pack_images=_opts["pack_images"], size_m=_opts["size_m"], use_selected=_opts["use_selected"])

    def invoke(self, context, event):
        if self.properties.is_property_set("filepath") and self.filepath:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        folder = tree_folder(self.filepath)
        name = os.path.splitext(os.path.basename(folder))[0] or "tree"
        settings = {"pack_images": self.pack_images, "size_m": self.size_m,
                    "use_selected": self.use_selected}
        try:
            mat, obj, info = load_and_build(context, folder, name, settings)
        except Exception as exc:            # noqa: BLE001 (reported, not a traceback)
            self.report({"ERROR"}, user_error(exc))
            return {"CANCELLED"}
        for i in info:
            self.report({"INFO"}, i)
        self.report({"INFO"}, f"{mat.name} on {obj.name}")
        return {"FINISHED"}


class IST_OT_cancel_job(bpy.types.Operator):
    """Stop the running decomposition (the scene is left untouched)"""
    bl_idname = "ist.cancel_job"
    bl_label = "Cancel Decomposition"
    bl_options = {"INTERNAL"}

    @classmethod
    def poll(cls, context):
        return bool(ACTIVE)

    def execute(self, context):
        t0 = time.monotonic()
        cancel_all(1.0)
        self.report({"INFO"}, f"decomposition cancelled ({time.monotonic() - t0:.2f} s)")
        return {"FINISHED"}


def _redraw(context):
    for win in context.window_manager.windows:
        for area in win.screen.areas:
            if area.type in {"VIEW_3D", "NODE_EDITOR", "STATUSBAR"}:
                area.tag_redraw()


def menu_import(self, context):
    self.layout.operator(IST_OT_import_capture.bl_idname, text="Measured Appearance (ist-capture)")
    self.layout.operator(IST_OT_import_tree.bl_idname, text="Inverse Shade Tree (.ist)")


classes = (IST_OT_import_capture, IST_OT_import_tree, IST_OT_cancel_job)
