# SPDX-License-Identifier: GPL-3.0-or-later
"""Compositing setup and atmosphere layer list operators."""
import bpy
from bpy.props import EnumProperty

from .. import compositing


class FCLOUDS_OT_setup_compositing(bpy.types.Operator):
    """Render the Blender scene with Cycles/EEVEE in a linked base scene (same objects and
    camera) and composite the clouds over it, depth-correctly"""
    bl_idname = "fclouds.setup_compositing"
    bl_label = "Setup Compositing"
    bl_options = {"REGISTER", "UNDO"}

    base_engine: EnumProperty(
        name="Base Engine", default="CYCLES",
        items=(("CYCLES", "Cycles", "Render the Blender scene with Cycles"),
               ("BLENDER_EEVEE_NEXT", "EEVEE", "Render the Blender scene with EEVEE")),
        description="Engine of the base scene rendered under the clouds")

    def execute(self, context):
        try:
            base = compositing.setup(context.scene, self.base_engine)
        except RuntimeError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Clouds composited over scene '{base.name}'")
        return {"FINISHED"}


class FCLOUDS_OT_layer_add(bpy.types.Operator):
    """Add an atmosphere layer above the last one"""
    bl_idname = "fclouds.layer_add"
    bl_label = "Add Atmosphere Layer"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        sfc = context.scene.fclouds
        last = sfc.layers[-1].altitude if len(sfc.layers) else -100.0
        item = sfc.layers.add()
        item.altitude = last + 100.0
        sfc.layer_index = len(sfc.layers) - 1
        return {"FINISHED"}


class FCLOUDS_OT_layer_remove(bpy.types.Operator):
    """Remove the active atmosphere layer"""
    bl_idname = "fclouds.layer_remove"
    bl_label = "Remove Atmosphere Layer"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return len(context.scene.fclouds.layers) > 0

    def execute(self, context):
        sfc = context.scene.fclouds
        sfc.layers.remove(sfc.layer_index)
        sfc.layer_index = max(0, min(sfc.layer_index, len(sfc.layers) - 1))
        return {"FINISHED"}


classes = (FCLOUDS_OT_setup_compositing, FCLOUDS_OT_layer_add, FCLOUDS_OT_layer_remove)
register, unregister = bpy.utils.register_classes_factory(classes)
