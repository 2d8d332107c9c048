# SPDX-License-Identifier: GPL-3.0-or-later
"""File ▸ Export / Import of Functional Clouds scene descriptions (.json, format v1)."""
import os

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..sync import export as ex
from ..sync import importer


def frame_path(path, frame):
    """``path`` with its last run of # replaced by the zero-padded frame number (at least as
    many digits as #); without #, _#### is inserted before the extension."""
    head, name = os.path.split(path)
    if "#" not in name:
        stem, ext = os.path.splitext(name)
        name = stem + "_####" + (ext or ".json")
    j = name.rindex("#")
    i = j
    while i > 0 and name[i - 1] == "#":
        i -= 1
    return os.path.join(head, name[:i] + str(frame).zfill(j - i + 1) + name[j + 1:])


class FCLOUDS_OT_export_scene(bpy.types.Operator, ExportHelper):
    """Export the scene's clouds, camera, lights and settings as a Functional Clouds scene
    description (.json, version 1) for the standalone renderer"""
    bl_idname = "fclouds.export_scene"
    bl_label = "Export Functional Clouds Scene"
    bl_options = {"REGISTER"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    validate: BoolProperty(name="Validate", default=True,
                           description="Check the result with the renderer's validator")
    animation: BoolProperty(
        name="Frame Range", default=False,
        description="Write one JSON per frame of the scene's frame range (or Start..End "
                    "below): the file name's #### becomes the frame number, e.g. "
                    "scene_####.json -> scene_0001.json (no # in the name: _#### is added)")
    frame_start: IntProperty(name="Start", default=-1,
                             description="First frame to write (-1: the scene's start frame)")
    frame_end: IntProperty(name="End", default=-1,
                           description="Last frame to write (-1: the scene's end frame)")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "validate")
        layout.prop(self, "animation")
        row = layout.row(align=True)
        row.active = self.animation
        row.prop(self, "frame_start")
        row.prop(self, "frame_end")

    def _write(self, context, path):
        base = os.path.dirname(os.path.abspath(path))
        try:
            data = ex.export_scene(context.evaluated_depsgraph_get(), base_dir=base,
                                   check=self.validate)
        except ex.SyncError as e:
            for p in e.problems:
                self.report({"ERROR"}, p)
            return None
        from ..render import scene as fc_scene
        try:
            fc_scene.dump(data, path)
        except (OSError, ValueError) as e:
            self.report({"ERROR"}, f"Cannot write {path}: {e}")
            return None
        return data

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        if not self.animation:
            data = self._write(context, path)
            if data is None:
                return {"CANCELLED"}
            self.report({"INFO"}, f"Exported {len(data['objects'])} cloud(s) to {path}")
            return {"FINISHED"}
        scene = context.scene
        f0 = scene.frame_start if self.frame_start < 0 else self.frame_start
        f1 = scene.frame_end if self.frame_end < 0 else self.frame_end
        if f1 < f0:
            self.report({"ERROR"}, f"Frame range {f0}..{f1} is empty")
            return {"CANCELLED"}
        keep = (scene.frame_current, scene.frame_subframe)
        written = []
        try:
            for f in range(f0, f1 + 1):
                scene.frame_set(f)
                fpath = frame_path(path, f)
                if self._write(context, fpath) is None:
                    return {"CANCELLED"}
                written.append(fpath)
        finally:
            scene.frame_set(keep[0], subframe=keep[1])
        self.report({"INFO"}, f"Exported frames {f0}..{f1} to {len(written)} files "
                              f"({written[0]} ...)")
        return {"FINISHED"}


class FCLOUDS_OT_import_scene(bpy.types.Operator, ImportHelper):
    """Import a Functional Clouds scene description (.json): builds its clouds (with
    perturbation children), camera, lights and settings"""
    bl_idname = "fclouds.import_scene"
    bl_label = "Import Functional Clouds Scene"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    import_camera: BoolProperty(name="Camera", default=True,
                                description="Create the camera and make it the scene camera")
    import_lights: BoolProperty(name="Lights", default=True, description="Create the lights")
    import_settings: BoolProperty(name="Settings", default=True,
                                  description="Apply render, world and atmosphere settings")

    def execute(self, context):
        from ..render import scene as fc_scene
        from ..render.errors import SceneError
        path = bpy.path.abspath(self.filepath)
        try:
            data = fc_scene.load(path)
        except SceneError as e:
            for p, m in e.problems[:10]:
                self.report({"ERROR"}, f"{p}: {m}")
            return {"CANCELLED"}
        base = os.path.dirname(os.path.abspath(path))
        try:
            clouds = importer.import_scene(data, context, base_dir=base,
                                           with_camera=self.import_camera,
                                           with_lights=self.import_lights,
                                           with_settings=self.import_settings)
        except (ValueError, KeyError) as e:
            self.report({"ERROR"}, f"Cannot import {path}: {e}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Imported {len(clouds)} cloud(s) from {path}")
        return {"FINISHED"}


def _menu_export(self, context):
    self.layout.operator(FCLOUDS_OT_export_scene.bl_idname,
                         text="Functional Clouds scene (.json)")


def _menu_import(self, context):
    self.layout.operator(FCLOUDS_OT_import_scene.bl_idname,
                         text="Functional Clouds scene (.json)")


classes = (FCLOUDS_OT_export_scene, FCLOUDS_OT_import_scene)
_reg, _unreg = bpy.utils.register_classes_factory(classes)


def register():
    _reg()
    bpy.types.TOPBAR_MT_file_export.append(_menu_export)
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    bpy.types.TOPBAR_MT_file_export.remove(_menu_export)
    _unreg()
