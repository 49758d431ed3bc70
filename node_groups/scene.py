"""A reference scene for checking a shade-tree material: pixels are texels.

Cycles CPU with denoising off, a box filter narrower than a pixel, no bounces, the
Standard view transform, a black world, and an orthographic camera looking straight
down at the plane (size_m), with the render resolution equal to the texel grid.
"""

import bpy

from .build import ensure_key_light


def reference_scene(tree, samples=1):
    """Reset to an empty file and set the scene up; returns (scene, key light object)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    H, W = tree.shape
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device, cy.samples, cy.use_denoising, cy.use_adaptive_sampling = "CPU", samples, False, False
    cy.max_bounces = 0
    cy.pixel_filter_type, cy.filter_width = "BOX", 0.01
    scene.render.resolution_x, scene.render.resolution_y = W, H
    scene.render.resolution_percentage = 100
    vs = scene.view_settings
    vs.view_transform, vs.look, vs.exposure, vs.gamma = "Standard", "None", 0.0, 1.0
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.world = bpy.data.worlds.new("black")
    scene.world.color = (0, 0, 0)
    cam = bpy.data.cameras.new("IST Camera")
    cam.type, cam.ortho_scale = "ORTHO", max(tree.size_m or (1.0, 1.0))
    cam_obj = bpy.data.objects.new("IST Camera", cam)
    cam_obj.location = (0, 0, 1)
    scene.collection.objects.link(cam_obj)
    scene.camera = cam_obj
    return scene, ensure_key_light(scene)
