"""Settings shared by the import operator and the panel, and the job's UI state."""

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

LEVELS = (("1d", "1D curves", "Deepest level: editable RGB Curves (default)"),
          ("2d", "2D maps", "Stop at 2D maps of half/difference angles"),
          ("tabular", "Tabular", "Tabular basis BRDFs (Blender cannot build nodes for this level)"))
COLOR_ON = (("brdf", "BRDF", "Colour lives in the basis BRDFs; weight maps are scalar"),
            ("weights", "Weights", "Colour lives in the weight maps"))
CURVES = (("rgb", "RGB", "Curves in RGB"), ("hsv", "HSV", "Curves in HSV"))

# Names shared with import_ops.IST_OT_import_capture (copied option by option).
DECOMPOSE_KEYS = ("terms", "levels", "color_on", "curves", "lam", "mu", "seed")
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


classes = (IST_PG_settings, IST_PG_job)


def register_props():
    bpy.types.Scene.ist_settings = PointerProperty(type=IST_PG_settings)
    bpy.types.WindowManager.ist_job = PointerProperty(type=IST_PG_job)


def unregister_props():
    del bpy.types.WindowManager.ist_job
    del bpy.types.Scene.ist_settings
