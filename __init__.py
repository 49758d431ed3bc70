"""Inverse Shade Trees: measured appearance -> editable shade-tree materials (Blender extension).

Enabling stays fast: nothing heavy is imported here; operators import the core inside
execute(). The core lives in ist_addon/ and never imports bpy.
"""

from . import operators


def register():
    operators.register()


def unregister():
    operators.unregister()
