"""Blender scene code (run under the ``bpy`` module) and scene specs (TOML).

``scenes/blender/`` imports bpy and is only ever run in a child process or by
Blender tests; the TOML specs in ``scenes/``, ``scenes/train/`` are plain data.
"""
