"""The "IST" sidebar panel (3D viewport and shader editor): options, coverage, progress."""

import bpy

from .props import DECOMPOSE_KEYS, SETTINGS_KEYS


def _coverage(layout, path):
    from . import coverage
    s = coverage.summary(bpy.path.abspath(path))
    if s is None:
        return
    box = layout.box()
    if not s["ok"]:
        col = box.column(align=True)
        col.alert = True
        col.label(text="Capture cannot be read:", icon="ERROR")
        col.label(text=s["error"][-120:])
        return
    col = box.column(align=True)
    col.label(text=f"{s['images']} images, {s['resolution'][0]} x {s['resolution'][1]} texels",
              icon="IMAGE_DATA")
    for what, n, (lo, hi) in (("Lights", s["lights"], s["light_zenith"]),
                              ("Views", s["views"], s["view_zenith"])):
        col.label(text=f"{what}: {n} directions, zenith {lo:.0f}\u00b0 - {hi:.0f}\u00b0")


def draw_ist(layout, context):
    s = context.scene.ist_settings
    job = context.window_manager.ist_job
    layout.prop(s, "capture_path", text="")
    _coverage(layout, s.capture_path)

    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.enabled = not job.running
    col.prop(s, "terms", text="Terms (0 = auto)")
    for k in DECOMPOSE_KEYS[1:]:
        col.prop(s, k)
    col.separator()
    col.prop(s, "use_selected")
    col.prop(s, "size_m")
    col.prop(s, "pack_images")

    if job.running:
        layout.progress(factor=job.progress / 100.0, type="BAR",
                        text=f"{job.stage} {job.progress:.0f}%")
        if job.message:
            layout.label(text=job.message)
        if job.objective:
            layout.label(text=f"Objective: {job.objective}")
        layout.operator("ist.cancel_job", text="Cancel", icon="CANCEL")
    else:
        row = layout.row()
        row.enabled = bool(s.capture_path)
        op = row.operator("import_scene.ist_capture", text="Decompose", icon="SHADING_TEXTURE")
        op.filepath = bpy.path.abspath(s.capture_path)
        for k in SETTINGS_KEYS:
            setattr(op, k, getattr(s, k))
        layout.operator("import_scene.ist", text="Import .ist ...", icon="FILE_FOLDER")

    note = layout.column(align=True)
    note.scale_y = 0.8
    note.label(text="The exact shade tree responds to", icon="LIGHT_SUN")
    note.label(text='the key light ("IST Key Light") only.')


class IST_PT_view3d(bpy.types.Panel):
    bl_label = "Inverse Shade Tree"
    bl_idname = "IST_PT_view3d"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "IST"

    def draw(self, context):
        draw_ist(self.layout, context)


class IST_PT_shader(bpy.types.Panel):
    bl_label = "Inverse Shade Tree"
    bl_idname = "IST_PT_shader"
    bl_space_type = "NODE_EDITOR"
    bl_region_type = "UI"
    bl_category = "IST"

    @classmethod
    def poll(cls, context):
        sd = context.space_data
        return sd is not None and getattr(sd, "tree_type", "") == "ShaderNodeTree"

    def draw(self, context):
        draw_ist(self.layout, context)


classes = (IST_PT_view3d, IST_PT_shader)
