"""Shader node construction from a shade tree (pure construction, no solving).

    node_groups.build.build_material(tree, name, image_dir=None, pack=False, light=None)
    node_groups.build.ensure_key_light(scene)      # the Sun "IST Key Light"
    node_groups.build.build_plane(tree, name)      # a size_m plane with texel-grid UVs
    node_groups.leaves                             # numpy side: curve points, map texels

Importing this package does not import bpy; build.py does.
"""
