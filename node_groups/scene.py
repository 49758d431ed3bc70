"""Headless render set-ups whose pixels are linear radiance.

`linear_render_settings`: Cycles CPU with denoising off, a box filter narrower than a
pixel, no bounces, the Standard view transform, 32-bit EXR output and a black world
(Blender 5 worlds come with a grey Background node, which is set to black too).
`reference_scene`: those settings plus an orthographic camera looking straight down at
the plane (size_m) with the render resolution equal to the texel grid: pixels are texels.
"""

import bpy

from .build import ensure_key_light


def linear_render_settings(scene, samples=1):
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device, cy.samples, cy.use_denoising, cy.use_adaptive_sampling = "CPU", samples, False, False
    cy.max_bounces = 0
    cy.pixel_filter_type, cy.filter_width = "BOX", 0.01
    cy.seed = 0
    scene.render.film_transparent = False
    scene.render.resolution_percentage = 100
    vs = scene.view_settings
    vs.view_transform, vs.look, vs.exposure, vs.gamma = "Standard", "None", 0.0, 1.0
    st = scene.render.image_settings
    st.file_format, st.color_depth = "OPEN_EXR", "32"
    world = bpy.data.worlds.new("IST black world")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        for node in world.node_tree.nodes:
            if node.bl_idname == "ShaderNodeBackground":
                node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
                node.inputs["Strength"].default_value = 0.0
    scene.world = world
    return scene


def reference_scene(tree, samples=1):
    """Reset to an empty file and set the scene up; returns (scene, key light object)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = linear_render_settings(bpy.context.scene, samples)
    H, W = tree.shape
    scene.render.resolution_x, scene.render.resolution_y = W, H
    cam = bpy.data.cameras.new("IST Camera")
    cam.type, cam.ortho_scale = "ORTHO", max(tree.size_m or (1.0, 1.0))
    cam_obj = bpy.data.objects.new("IST Camera", cam)
    cam_obj.location = (0, 0, 1)
    scene.collection.objects.link(cam_obj)
    scene.camera = cam_obj
    return scene, ensure_key_light(scene)
