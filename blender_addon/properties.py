"""The add-on's scene settings: ``scene.facemanifold`` (one PropertyGroup).

The sliders act on the mesh through drivers (see ``bake``): keyframed, played back or
``frame_set``, no Python runs. Their only update callback tags the scene for the
depsgraph when a slider is typed, dragged or set from Python (a direct assignment to a
PropertyGroup property does not re-evaluate drivers that read it otherwise; animation
does not need the tag and does not call it).
"""

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty

from ._compat import landmarks

EXPRESSIONS = landmarks.EXPRESSIONS
_LABELS = {"eyes_close": "Eyes Close", "blink_left": "Blink Left", "blink_right": "Blink Right"}


def label(e: str) -> str:
    return _LABELS.get(e, e.replace("_", " ").title())


EXPRESSION_ITEMS = [(e, label(e), f"The {label(e).lower()} manifold") for e in EXPRESSIONS]

def _tag_scene(self, context):
    self.id_data.update_tag()


_annotations = {
    e: FloatProperty(
        update=_tag_scene,
        name=label(e), min=0.0, max=1.0, default=0.0, subtype="FACTOR",
        description=f"Activation of {label(e).lower()}: manifold coordinate L / L_max",
    )
    for e in EXPRESSIONS
}
_annotations.update(
    model_path=StringProperty(name="Model", subtype="FILE_PATH",
                              description="Expression model (NPZ) baked onto the face"),
    synth_expression=EnumProperty(name="Expression", items=EXPRESSION_ITEMS,
                                  description="Expression keyed by Synthesize"),
    synth_frames=IntProperty(name="Frames", default=41, min=3, soft_max=500,
                             description="Length of the neutral -> apex -> neutral sequence"),
)

FACEMANIFOLD_PG_settings = type(
    "FACEMANIFOLD_PG_settings", (bpy.types.PropertyGroup,), {"__annotations__": _annotations}
)
