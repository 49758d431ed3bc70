"""Synthetic captures with ground truth: analytic BRDFs, masks, normal/tangent maps.

`make_capture(out_dir, preset='demo', ...)` writes an ist-capture v1 folder
(docs/capture-format.md) plus truth/ (masks, normals, tangents, materials.json: "Ground truth"); see
generator.py.  Presets: 'tiny' (tests), 'demo' (make demo), 'bench' (512x512x400).
"""

from .generator import FORMATS, PRESETS, make_capture, render, texel_positions, write_half_exr

__all__ = ["FORMATS", "PRESETS", "make_capture", "render", "texel_positions", "write_half_exr"]
