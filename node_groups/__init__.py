"""Shader node construction from a shade tree (pure construction, no solving)."""
