"""Settings shared by the import operator and the panel, and the job's UI state.

Scene.ist_settings          decompose options (saved with the .blend)
Scene.ist_capture           capture options: port, plan, trigger, folders, gantry (saved)
WindowManager.ist_job       the running decomposition (runtime only, never saved)
WindowManager.ist_capture_job   the running or last capture (runtime only)
"""

import math

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

LEVELS = (("1d", "1D curves", "Deepest level: editable RGB Curves (default)"),
          ("2d", "2D maps", "Stop at 2D maps of half/difference angles"),
          ("tabular", "Tabular", "Tabular basis BRDFs (Blender cannot build nodes for this level)"))
COLOR_ON = (("brdf", "BRDF", "Colour lives in the basis BRDFs; weight maps are scalar"),
            ("weights", "Weights", "Colour lives in the weight maps"))
CURVES = (("rgb", "RGB", "Curves in RGB"), ("hsv", "HSV", "Curves in HSV"))
GRIDS = (("isotropic", "Isotropic", "theta_h x theta_d x phi_d grid; trees go down to 1D curves"),
         ("anisotropic", "Anisotropic", "Parabolic map of the half vector (brushed or woven "
                                        "materials); trees stop at 2D maps"))
NORMALS = (("auto", "Auto", "Per-texel normal and tangent maps when the sample is not planar"),
           ("on", "On", "Estimate a normal and tangent per texel (embossed or curved samples)"),
           ("off", "Off", "Flat sample: one frame for every texel"))
TANGENT_AXIS = (("wide", "Wide Lobe Axis", "Tangent along the wider axis of the highlight"),
                ("narrow", "Narrow Lobe Axis", "Tangent along the narrower axis (brushed metal: "
                                               "the brushing direction)"))

# Names shared with import_ops.IST_OT_import_capture (copied option by option).
DECOMPOSE_KEYS = ("terms", "levels", "color_on", "curves", "lam", "mu", "seed", "grid", "normals",
                  "normal_iterations", "tangent_axis")
SETTINGS_KEYS = DECOMPOSE_KEYS + ("pack_images", "size_m", "use_selected")


def decompose_props():
    """The decomposition options as annotations (same defaults as the core)."""
    return {
        "terms": IntProperty(name="Terms", default=0, min=0, max=12,
                             description="Number of basis materials K; 0 = auto (held-out error, up to 5)"),
        "levels": EnumProperty(name="Levels", items=LEVELS, default="1d"),
        "color_on": EnumProperty(name="Color On", items=COLOR_ON, default="brdf"),
        "curves": EnumProperty(name="Curves", items=CURVES, default="rgb"),
        "lam": FloatProperty(name="Sparsity (lambda)", default=100.0, min=0.0, soft_max=1000.0,
                             description="Sparsity weight, in units of var(V)"),
        "mu": FloatProperty(name="Sum to One (mu)", default=10.0, min=0.0, soft_max=1000.0,
                            description="Weights-sum-to-one weight, in units of var(V)"),
        "seed": IntProperty(name="Seed", default=0, min=0),
        "grid": EnumProperty(name="BRDF Grid", items=GRIDS, default="isotropic"),
        "normals": EnumProperty(name="Normal Maps", items=NORMALS, default="auto",
                                description="Per-texel frames (Tree 3, Section 5)"),
        "normal_iterations": IntProperty(name="Normal Iterations", default=3, min=0, max=20,
                                         description="Section 5 refinements of the frames against "
                                                     "the factored bases; 0 = the Ward fit's frames"),
        "tangent_axis": EnumProperty(name="Tangent Axis", items=TANGENT_AXIS, default="wide"),
        "pack_images": BoolProperty(name="Pack Images", default=False,
                                    description="Pack the textures into the .blend instead of saving "
                                                "EXR files beside it (always packed while the .blend is unsaved)"),
        "size_m": FloatProperty(name="Plane Size", default=0.0, min=0.0, unit="LENGTH",
                                description="Width of the new plane; 0 = the capture's size "
                                            "(or 1 m when it has none)"),
        "use_selected": BoolProperty(name="Use Selected Mesh", default=True,
                                     description="Assign the material to the active mesh instead of a new plane"),
    }


def _capture_changed(self, context):
    from . import coverage
    coverage.summary(bpy.path.abspath(self.capture_path))


class IST_PG_settings(bpy.types.PropertyGroup):
    __annotations__ = dict(
        capture_path=StringProperty(name="Capture", subtype="FILE_PATH", update=_capture_changed,
                                    description="ist-capture folder or capture.json, DiLiGenT folder, .lp file"),
        **decompose_props())


class IST_PG_job(bpy.types.PropertyGroup):
    """Runtime state of the running decomposition (WindowManager: never saved)."""
    running: BoolProperty(default=False)
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=100.0, subtype="PERCENTAGE")
    stage: StringProperty(default="")
    message: StringProperty(default="")
    objective: StringProperty(default="")


# ------------------------------------------------------------------ capture

# The core's default (ist_addon.acquire.axes.DEFAULT_MAP; a test keeps them equal). Not
# imported: enabling the add-on must not import the core.
DEFAULT_AXIS_MAP = "light_az=X,light_el=Y,view_az=Z,view_el=A"
NO_PORT = "NONE"

# The port enum's items, numbered from 0 so that a new scene (value 0) picks the first
# port. Blender does not copy the strings a dynamic `items` callback
# returns, so the list must stay referenced from Python: it lives here, replaced only
# by scan_ports() (the Refresh button), never rebuilt inside the callback.
_PORT_ITEMS = []
_PORT_SCAN = {"done": False, "error": None}


def scan_ports():
    """List serial ports with pyserial (serial.tools.list_ports.comports()); returns the
    enum items. Never raises: a failure becomes the single 'no port' item with a reason."""
    items, error = [], None
    try:
        from serial.tools import list_ports
        found = sorted(list_ports.comports(), key=lambda p: p.device)
    except ImportError:
        found, error = [], "pyserial is not installed (it ships with the extension's wheels)"
    except Exception as exc:                # noqa: BLE001 (a broken udev or registry entry)
        found, error = [], f"listing the serial ports failed: {type(exc).__name__}: {exc}"
    for i, p in enumerate(found):
        desc = p.description if p.description and p.description != "n/a" else ""
        hwid = p.hwid if p.hwid and p.hwid != "n/a" else ""
        items.append((p.device, f"{p.device}  {desc}".strip(),
                      "; ".join(x for x in (p.device, desc, hwid) if x), i))
    if not items:
        items.append((NO_PORT, "No serial port found",
                      (error + ". " if error else "") + "Connect the gantry and press Refresh, or "
                      "type a device or a pyserial URL (socket://host:port) in Override", 0))
    _PORT_ITEMS[:] = items
    _PORT_SCAN.update(done=True, error=error)
    return _PORT_ITEMS


def port_items(self, context):
    if not _PORT_SCAN["done"]:
        scan_ports()
    return _PORT_ITEMS


def ports_found():
    """The listed devices (empty when none was found), from the last scan."""
    if not _PORT_SCAN["done"]:
        scan_ports()
    return [it[0] for it in _PORT_ITEMS if it[0] != NO_PORT]


def resolve_port(cap):
    """The port the capture uses: the override when typed, else the picked device, else None."""
    text = cap.port_override.strip()
    if text:
        return text
    devices = ports_found()
    try:
        picked = cap.port
    except (TypeError, ValueError):
        picked = ""
    return picked if picked in devices else None


COLOR_SPACES = (("linear", "Linear", "Images hold linear radiance (raw/EXR)"),
                ("srgb", "sRGB", "Images are sRGB-encoded (camera JPEG/PNG)"))

# Option names passed to job.capture_argv (the rest are the port, plan and folders).
CAPTURE_KEYS = ("baud", "axis_map", "no_home", "incoming_pattern", "feed", "timeout", "move_timeout",
                "home_timeout", "image_timeout", "trigger_timeout", "stable", "poll", "color_space")


class IST_PG_capture(bpy.types.PropertyGroup):
    """Capture options (Scene.ist_capture), one property per option of `python -m ist_addon
    plan` and `python -m ist_addon capture`."""
    port: EnumProperty(name="Port", items=port_items,
                       description="Serial port of the gantry controller (press Refresh after plugging it in)")
    port_override: StringProperty(name="Override",
                                  description="Port to use instead of the list: a device (/dev/ttyUSB0, "
                                              "COM3, /dev/pts/4) or a pyserial URL (socket://host:port, "
                                              "rfc2217://host:port)")
    baud: IntProperty(name="Baud", default=115200, min=300, max=4000000)
    axis_map: StringProperty(name="Axis Map", default=DEFAULT_AXIS_MAP,
                             description="quantity=AXIS[*scale][+offset],... for light_az, light_el, "
                                         "view_az, view_el (or a .json file)")
    no_home: BoolProperty(name="No Homing", default=False,
                          description="Do not home ($H) before the first shot (a rig without limit switches)")
    feed: FloatProperty(name="Feed", default=0.0, min=0.0,
                        description="Feed rate of G1 moves (units/min); 0 = G0 rapids")
    # plan
    plan_path: StringProperty(name="Plan", subtype="FILE_PATH", default="//capture_plan.json",
                              description="ist-plan JSON: written by Make Plan, or an existing plan")
    views: IntProperty(name="Views", default=8, min=1, soft_max=64, description="Number of camera directions")
    lights: IntProperty(name="Lights", default=16, min=1, soft_max=256, description="Light directions per view")
    max_zenith: FloatProperty(name="Max Zenith", subtype="ANGLE", default=math.radians(75.0),
                              min=math.radians(1.0), max=math.radians(89.0),
                              description="No light or camera beyond this zenith angle")
    dense_fraction: FloatProperty(name="Dense Fraction", default=0.5, min=0.0, max=1.0, subtype="FACTOR",
                                  description="Share of each view's lights placed in the mirror and "
                                              "back-scatter lobes (Section 3)")
    lobe: FloatProperty(name="Lobe", subtype="ANGLE", default=math.radians(20.0),
                        min=math.radians(1.0), max=math.radians(90.0),
                        description="Half-angle of the densified lobes")
    min_separation: FloatProperty(name="Min Separation", subtype="ANGLE", default=math.radians(5.0),
                                  min=0.0, max=math.radians(90.0),
                                  description="Smallest angle between light and camera")
    plan_seed: IntProperty(name="Seed", default=0, min=0)
    plan_plot: BoolProperty(name="Coverage Plot", default=True,
                            description="Also write <plan>_coverage.png (needs matplotlib)")
    # camera and folders
    trigger_cmd: StringProperty(name="Trigger", default="gcode:M8;G4 P0.2;M9",
                                description="'gcode:BLOCKS' sent to the gantry (an output pin wired to "
                                            "the camera), or a shell command (a tethering tool; gets "
                                            "$IST_SHOT and $IST_SHOT_NAME)")
    incoming_dir: StringProperty(name="Incoming", subtype="DIR_PATH",
                                 description="Folder where the camera or tethering tool puts new images")
    incoming_pattern: StringProperty(name="Pattern", default="*",
                                     description="Glob of the image files to pick up")
    out_dir: StringProperty(name="Capture Folder", subtype="DIR_PATH",
                            description="ist-capture folder to write (new or empty), or a started "
                                        "capture of the same plan to resume")
    color_space: EnumProperty(name="Color Space", items=COLOR_SPACES, default="linear")
    # timing
    timeout: FloatProperty(name="Reply Timeout", default=10.0, min=0.1, unit="TIME_ABSOLUTE",
                           description="Time for one G-code reply or status report")
    move_timeout: FloatProperty(name="Move Timeout", default=120.0, min=0.1, unit="TIME_ABSOLUTE")
    home_timeout: FloatProperty(name="Home Timeout", default=120.0, min=0.1, unit="TIME_ABSOLUTE")
    image_timeout: FloatProperty(name="Image Timeout", default=30.0, min=0.1, unit="TIME_ABSOLUTE",
                                 description="Time for the new image to arrive after the trigger")
    trigger_timeout: FloatProperty(name="Trigger Timeout", default=30.0, min=0.1, unit="TIME_ABSOLUTE",
                                   description="Time limit of a shell trigger command")
    stable: FloatProperty(name="Stable After", default=0.5, min=0.0, unit="TIME_ABSOLUTE",
                          description="A new file is complete once its size stays the same this long")
    poll: FloatProperty(name="Status Poll", default=0.1, min=0.005, unit="TIME_ABSOLUTE")
    show_advanced: BoolProperty(name="Advanced", default=False)


class IST_PG_capture_job(bpy.types.PropertyGroup):
    """The running (or last) capture (WindowManager: never saved, outside undo)."""
    running: BoolProperty(default=False)
    stopping: BoolProperty(default=False)
    stage: StringProperty(default="")
    message: StringProperty(default="")
    done: IntProperty(default=0)
    total: IntProperty(default=0)
    shot: IntProperty(default=-1)
    elapsed: FloatProperty(default=0.0)
    result: StringProperty(default="")        # '', 'DONE', 'FAILED', 'CANCELLED'
    error: StringProperty(default="")
    out_dir: StringProperty(default="")       # the capture folder of the last run


classes = (IST_PG_settings, IST_PG_job, IST_PG_capture, IST_PG_capture_job)


def register_props():
    bpy.types.Scene.ist_settings = PointerProperty(type=IST_PG_settings)
    bpy.types.WindowManager.ist_job = PointerProperty(type=IST_PG_job)
    bpy.types.Scene.ist_capture = PointerProperty(type=IST_PG_capture)
    bpy.types.WindowManager.ist_capture_job = PointerProperty(type=IST_PG_capture_job)


def unregister_props():
    del bpy.types.WindowManager.ist_capture_job
    del bpy.types.Scene.ist_capture
    del bpy.types.WindowManager.ist_job
    del bpy.types.Scene.ist_settings
