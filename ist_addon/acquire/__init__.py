"""Acquisition: capture plans, a GRBL gantry over a serial port, and a resumable capture run.

Modules, one job each:
  plan        ist-plan v1: generate (Section 3 densification), validate, hash, plot
  axes        light/view directions -> rig axis positions (the axis-map config)
  grbl        a GRBL 1.1 line-protocol client over pyserial
  trigger     camera triggers (G-code output pin or a tethering command) and image pickup
  run         the incremental, atomic, resumable capture run writing ist-capture v1
  plan_cmd, capture_cmd   the `plan` and `capture` commands of `python -m ist_addon`

Never imports bpy.
"""
