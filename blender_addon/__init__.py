"""Face Manifold: drive a face mesh through learned 3D expression manifolds.

Blender extension for facemanifold (Liao & Medioni, "3D Face Tracking and
Expression Inference from a 2D Sequence Using Manifold Learning", CVPR 2008).
View3D > Sidebar > Face Manifold:

- Add Face: the built-in rigged face with its 42 landmarks.
- Load Model: bakes Algorithm 1 (L -> X) of every expression manifold into shape
  keys on the active face, driven by the eight sliders ``scene.facemanifold.<expr>``
  (no Python runs during playback; see ``bake``).
- Synthesize: keys neutral -> apex -> neutral of one expression (paper Figure 11).
- Import Track: keys head pose and activations from ``facemanifold track``'s track.csv.

With facemanifold importable the model's own ``ExpressionModel.synthesize`` is used;
otherwise the synthesis table the model file carries.

Run-time dependencies: numpy only (stock Blender). bpy is imported by the modules that
need it (``bake``, ``operators``, ``panel``, ``properties``) and by ``register``; the readers
and deformers (``model_io``, ``track_io``, ``deform``) import without Blender.
"""


def _classes() -> tuple:
    """Registered in order, unregistered in reverse."""
    from . import operators, panel, properties

    return (
        properties.FACEMANIFOLD_PG_settings,
        operators.FACEMANIFOLD_OT_add_face,
        operators.FACEMANIFOLD_OT_load_model,
        operators.FACEMANIFOLD_OT_synthesize,
        operators.FACEMANIFOLD_OT_import_track,
        panel.VIEW3D_PT_facemanifold,
    )


def register():
    import bpy

    from . import properties

    for cls in _classes():
        bpy.utils.register_class(cls)
    bpy.types.Scene.facemanifold = bpy.props.PointerProperty(type=properties.FACEMANIFOLD_PG_settings)


def unregister():
    import bpy

    from . import operators

    del bpy.types.Scene.facemanifold
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
    operators.MODELS.clear()
