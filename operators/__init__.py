"""Blender operators and panels. Thin: gather settings, run the core, build nodes."""

import bpy

# Registered in this order, unregistered in reverse.
classes = ()


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
