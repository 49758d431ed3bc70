"""Drop a capture.json on the 3D viewport; import menu entries; stop jobs on file load
(a capture is stopped with a feed hold and a soft reset; Start resumes it)."""

import bpy
from bpy.app.handlers import persistent

from . import capture_ops, import_ops


class IST_FH_capture(bpy.types.FileHandler):
    bl_idname = "IST_FH_capture"
    bl_label = "Measured appearance capture (ist-capture)"
    bl_import_operator = "import_scene.ist_capture"
    bl_file_extensions = ".json"

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"


@persistent
def _load_pre(*_args):
    # A job belongs to the file it was started in.
    import_ops.cancel_all(1.0)
    capture_ops.stop_all()


def register_handlers():
    bpy.types.TOPBAR_MT_file_import.append(import_ops.menu_import)
    bpy.app.handlers.load_pre.append(_load_pre)


def unregister_handlers():
    import_ops.cancel_all(1.0)
    capture_ops.stop_all()
    if _load_pre in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_load_pre)
    bpy.types.TOPBAR_MT_file_import.remove(import_ops.menu_import)


classes = (IST_FH_capture,)
