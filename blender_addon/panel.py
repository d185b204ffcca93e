"""View3D sidebar, tab "Face Manifold"."""

import bpy

from . import bake
from .properties import EXPRESSIONS


class VIEW3D_PT_facemanifold(bpy.types.Panel):
    bl_label = "Face Manifold"
    bl_idname = "VIEW3D_PT_facemanifold"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Face Manifold"

    def draw(self, context):
        layout = self.layout
        st = context.scene.facemanifold
        col = layout.column(align=True)
        col.operator("facemanifold.add_face", icon="MONKEY")
        col.operator("facemanifold.load_model", icon="FILE_FOLDER")
        if st.model_path:
            layout.label(text=bpy.path.basename(st.model_path), icon="CHECKMARK")
        face = bake.find_face(context.active_object) if context.active_object else None
        if face is None:
            layout.label(text="Select a face with landmarks", icon="INFO")
        col = layout.column(align=True)
        for e in EXPRESSIONS:
            col.prop(st, e, slider=True)
        box = layout.box()
        box.prop(st, "synth_expression")
        box.prop(st, "synth_frames")
        op = box.operator("facemanifold.synthesize", icon="ANIM")
        op.expression, op.frames = st.synth_expression, st.synth_frames
        layout.operator("facemanifold.import_track", icon="TRACKER")
