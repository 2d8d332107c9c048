# SPDX-License-Identifier: GPL-3.0-or-later
"""Look presets (cloud material + texture) and quality presets (render settings) in Blender's
preset menus (the preset button next to the panel header).

Presets are Python files in ``<user scripts>/presets/fclouds/look`` and ``.../quality``
(``bpy.utils.user_resource('SCRIPTS', path="presets/fclouds/...")``). The extension ships a
few in ``addon/presets/`` and copies the missing ones there on register, so they appear next
to the user's own (saved with the + button, removed with −). A shipped file the user edited
or deleted is never overwritten or restored: copying happens only for names not present.
"""
import os
import shutil

import bpy
from bl_operators.presets import AddPresetBase
from bpy.types import Menu, Operator

LOOK_SUBDIR = "fclouds/look"
QUALITY_SUBDIR = "fclouds/quality"
SHIPPED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "presets")

LOOK_VALUES = [f"bpy.context.object.fclouds.{k}" for k in (
    "material_type", "density", "edge", "albedo", "emission", "phase_g", "phase_g2",
    "phase_blend", "texture_type", "texture_mode", "noise_frequency", "noise_octaves",
    "noise_gain", "noise_lacunarity", "noise_stretch", "noise_resolution")]
QUALITY_VALUES = [f"bpy.context.scene.fclouds.{k}" for k in (
    "quality_preset", "tolerance", "samples_per_pixel", "transmittance_epsilon", "use_max_step", "max_step",
    "jitter", "leaf_tile", "adaptive_pixels")]


def user_preset_dir(subdir, create=True):
    return bpy.utils.user_resource("SCRIPTS", path=os.path.join("presets", subdir),
                                   create=create)


def install_shipped_presets():
    """Copy shipped presets missing from the user's preset folders; returns the copied paths."""
    copied = []
    for sub, subdir in (("look", LOOK_SUBDIR), ("quality", QUALITY_SUBDIR)):
        src = os.path.join(SHIPPED, sub)
        if not os.path.isdir(src):
            continue
        try:
            dst = user_preset_dir(subdir)
        except (OSError, ValueError):
            continue
        if not dst:
            continue
        for name in sorted(os.listdir(src)):
            if name.endswith(".py") and not os.path.exists(os.path.join(dst, name)):
                try:
                    shutil.copyfile(os.path.join(src, name), os.path.join(dst, name))
                    copied.append(os.path.join(dst, name))
                except OSError as e:
                    print(f"functional_clouds: cannot install preset {name}: {e}")
    return copied


class FCLOUDS_MT_look_presets(Menu):
    bl_label = "Cloud Look Presets"
    preset_subdir = LOOK_SUBDIR
    preset_operator = "script.execute_preset"
    draw = Menu.draw_preset


class FCLOUDS_MT_quality_presets(Menu):
    bl_label = "Cloud Quality Presets"
    preset_subdir = QUALITY_SUBDIR
    preset_operator = "script.execute_preset"
    draw = Menu.draw_preset


class FCLOUDS_OT_look_preset_add(AddPresetBase, Operator):
    """Save the active cloud's material and texture as a look preset (or remove one)"""
    bl_idname = "fclouds.look_preset_add"
    bl_label = "Add Cloud Look Preset"
    preset_menu = "FCLOUDS_MT_look_presets"
    preset_subdir = LOOK_SUBDIR
    preset_defines = ["obj = bpy.context.object"]
    preset_values = LOOK_VALUES

    @classmethod
    def poll(cls, context):
        ob = context.object
        return ob is not None and getattr(ob, "fclouds", None) is not None and ob.fclouds.is_cloud


class FCLOUDS_OT_quality_preset_add(AddPresetBase, Operator):
    """Save the scene's Functional Clouds render settings as a quality preset (or remove one)"""
    bl_idname = "fclouds.quality_preset_add"
    bl_label = "Add Cloud Quality Preset"
    preset_menu = "FCLOUDS_MT_quality_presets"
    preset_subdir = QUALITY_SUBDIR
    preset_defines = ["scene = bpy.context.scene"]
    preset_values = QUALITY_VALUES


def draw_look_header(layout):
    row = layout.row(align=True)
    row.menu("FCLOUDS_MT_look_presets", text=FCLOUDS_MT_look_presets.bl_label)
    row.operator("fclouds.look_preset_add", text="", icon="ADD")
    row.operator("fclouds.look_preset_add", text="", icon="REMOVE").remove_active = True


def draw_quality_header(layout):
    row = layout.row(align=True)
    row.menu("FCLOUDS_MT_quality_presets", text=FCLOUDS_MT_quality_presets.bl_label)
    row.operator("fclouds.quality_preset_add", text="", icon="ADD")
    row.operator("fclouds.quality_preset_add", text="", icon="REMOVE").remove_active = True


classes = (FCLOUDS_MT_look_presets, FCLOUDS_MT_quality_presets, FCLOUDS_OT_look_preset_add,
           FCLOUDS_OT_quality_preset_add)
_reg, _unreg = bpy.utils.register_classes_factory(classes)


def register():
    _reg()
    install_shipped_presets()


def unregister():
    _unreg()
