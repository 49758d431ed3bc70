"""Inverse Shade Trees core: capture -> reflectance matrix -> ACLS -> shade tree.

Blender-free: this package never imports bpy, so the background process, the command
line and most tests run it with plain Python. Lawrence et al., SIGGRAPH 2006.
"""

__version__ = "0.1.0"
