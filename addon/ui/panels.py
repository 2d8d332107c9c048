# SPDX-License-Identifier: GPL-3.0-or-later
"""Object properties / 3D view N-panel for clouds, render settings, fog and layers."""
import bpy

from .. import preset_menus
from ..sync import export as ex

ENGINE_ID = "FUNCTIONAL_CLOUDS"


def _cloud(context):
    ob = context.object if hasattr(context, "object") else None
    return ex.cloud_of(ob or context.active_object)


class FCLOUDS_UL_perturbations(bpy.types.UIList):
    """Perturbation children of a cloud (a collection-less list: drawn from the children)"""
    bl_idname = "FCLOUDS_UL_perturbations"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=item.name, icon="SPHERE")
        row.prop(item.fclouds, "perturbation_amplitude", text="")


def draw_cloud(layout, context, ob):
    fc = ob.fclouds
    col = layout.column()
    col.prop(fc, "primitive")
    p = fc.primitive
    if p in ("ELLIPSOID", "HYPERBOLOID"):
        col.prop(fc, "radii")
    elif p in ("CYLINDER", "CONE", "PARABOLOID"):
        row = col.row(align=True)
        row.prop(fc, "radii", index=0, text="a")
        row.prop(fc, "radii", index=1, text="b")
    if p == "HYPERBOLOID":
        col.prop(fc, "sheets", expand=True)
    if p == "PLANE":
        col.prop(fc, "plane_normal")
        col.prop(fc, "plane_offset")
    if p == "GENERAL":
        grid = col.grid_flow(columns=2, align=True)
        for i, n in enumerate(ex.fn.COEFF_NAMES):
            grid.prop(fc, "coefficients", index=i, text=n)
    box = col.box()
    box.prop(fc, "use_bounds")
    if fc.use_bounds:
        row = box.row()
        row.column().prop(fc, "bounds_min")
        row.column().prop(fc, "bounds_max")
    elif p in ex.UNBOUNDED:
        box.label(text="Unbounded primitive: enable Bounds", icon="ERROR")
    col.separator()
    col.label(text="Perturbations")
    kids = ex.perturbation_children(ob)
    row = col.row()
    # a UIList needs a collection: list the children via a temporary-free draw
    sub = row.column(align=True)
    for i, k in enumerate(kids):
        r = sub.row(align=True)
        icon = "RADIOBUT_ON" if i == fc.perturbation_index else "RADIOBUT_OFF"
        op = r.operator("fclouds.select_perturbation", text="", icon=icon, emboss=False)
        op.index = i
        r.label(text=k.name)
        r.prop(k.fclouds, "perturbation_amplitude", text="")
    if not kids:
        sub.label(text="No perturbations", icon="INFO")
    ops = row.column(align=True)
    ops.operator("fclouds.add_perturbation", text="", icon="ADD")
    ops.operator("fclouds.remove_perturbation", text="", icon="REMOVE")
    ops.operator("fclouds.select_perturbation", text="", icon="RESTRICT_SELECT_OFF")
    col.prop(fc, "perturbation_index", text="Active")
    col.separator()
    row = col.row(align=True)
    row.prop(fc, "proxy_resolution")
    row.prop(fc, "proxy_auto", text="", icon="FILE_REFRESH")
    col.operator("fclouds.update_proxy", icon="MESH_ICOSPHERE")
    draw_generator(col, fc)
    col.separator()
    col.label(text="Wind")
    col.prop(fc, "wind", text="")
    col.prop(fc, "wind_drift")
    problems = ex._Problems()
    ex.cloud_dict(ob, problems)
    for msg in problems[:4]:
        col.label(text=msg, icon="ERROR")


def draw_generator(layout, fc):
    if fc.generator_kind == "NONE":
        return
    layout.separator()
    box = layout.box()
    box.prop(fc, "generator_kind")
    row = box.row(align=True)
    row.prop(fc, "generator_seed")
    if fc.generator_kind == "CLASSIC":
        row.prop(fc, "generator_bumps")
        box.prop(fc, "generator_dims")
    else:
        row.prop(fc, "generator_size")
    box.operator("fclouds.regenerate_cloud", icon="FILE_REFRESH")


def draw_material(layout, ob):
    fc = ob.fclouds
    col = layout.column()
    col.prop(fc, "material_type", expand=True)
    if fc.material_type == "SURFACE":
        col.prop(fc, "surface_color")
        col.prop(fc, "surface_shading")
        for k in ("ambient", "diffuse", "specular", "shininess"):
            col.prop(fc, k)
        return
    col.prop(fc, "density")
    col.prop(fc, "edge")
    col.prop(fc, "albedo")
    col.prop(fc, "emission")
    sub = col.column(align=True)
    sub.prop(fc, "phase_g")
    sub.prop(fc, "phase_g2")
    sub.prop(fc, "phase_blend")
    col.separator()
    col.prop(fc, "texture_type")
    if fc.texture_type == "NOISE":
        for k in ("noise_seed", "noise_frequency", "noise_octaves", "noise_gain",
                  "noise_lacunarity", "noise_offset", "noise_stretch", "noise_resolution"):
            col.prop(fc, k)
    elif fc.texture_type == "GRID":
        col.prop(fc, "grid_file")
        col.prop(fc, "grid_size")
        col.prop(fc, "grid_wrap")
    if fc.texture_type != "NONE":
        col.prop(fc, "texture_mode")


class FCLOUDS_PT_object(bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_object"
    bl_label = "Functional Cloud"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        ob = context.object
        return ob is not None and (ex.is_cloud(ob) or ex.is_perturbation(ob))

    def draw(self, context):
        ob = context.object
        layout = self.layout
        layout.use_property_split = True
        if ex.is_perturbation(ob):
            layout.prop(ob.fclouds, "perturbation_amplitude")
            if ob.parent is not None:
                layout.label(text=f"Perturbs '{ob.parent.name}'", icon="OUTLINER_OB_EMPTY")
            return
        draw_cloud(layout, context, ob)


class FCLOUDS_PT_object_material(bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_object_material"
    bl_label = "Cloud Material"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"
    bl_parent_id = "FCLOUDS_PT_object"

    @classmethod
    def poll(cls, context):
        return context.object is not None and ex.is_cloud(context.object)

    def draw(self, context):
        preset_menus.draw_look_header(self.layout)
        self.layout.use_property_split = True
        draw_material(self.layout, context.object)


class FCLOUDS_PT_view3d(bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_view3d"
    bl_label = "Functional Cloud"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Clouds"

    @classmethod
    def poll(cls, context):
        return _cloud(context) is not None

    def draw(self, context):
        ob = _cloud(context)
        layout = self.layout
        layout.label(text=ob.name, icon="OUTLINER_DATA_VOLUME")
        draw_cloud(layout, context, ob)
        layout.separator()
        draw_material(layout, ob)


class FCLOUDS_PT_view3d_add(bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_view3d_add"
    bl_label = "Add"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Clouds"

    def draw(self, context):
        col = self.layout.column(align=True)
        col.operator_menu_enum("fclouds.add_cloud", "kind", text="Add Cloud",
                               icon="OUTLINER_DATA_VOLUME")
        col.operator_menu_enum("fclouds.add_primitive", "primitive")


class _RenderPanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"

    @classmethod
    def poll(cls, context):
        return context.engine == ENGINE_ID


class FCLOUDS_PT_render(_RenderPanel, bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_render"
    bl_label = "Functional Clouds"

    def draw(self, context):
        sfc = context.scene.fclouds
        layout = self.layout
        preset_menus.draw_quality_header(layout)
        layout.use_property_split = True
        layout.prop(sfc, "quality_preset")
        col = layout.column()
        for k in ("tolerance", "samples_per_pixel", "transmittance_epsilon"):
            col.prop(sfc, k)
        row = col.row(heading="Limit Step")
        row.prop(sfc, "use_max_step", text="")
        sub = row.row()
        sub.active = sfc.use_max_step
        sub.prop(sfc, "max_step", text="")
        col.prop(sfc, "jitter")
        col.prop(sfc, "seed")
        col.prop(sfc, "leaf_tile")
        col.prop(sfc, "adaptive_pixels")
        col.prop(sfc, "use_multiple_scattering")
        if sfc.use_multiple_scattering:
            for k in ("ms_octaves", "ms_a", "ms_b", "ms_c"):
                col.prop(sfc, k)
        col.prop(sfc, "ambient_strength")
        col.prop(sfc, "ambient_occlusion")


class FCLOUDS_PT_compositing(_RenderPanel, bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_compositing"
    bl_label = "Clouds over Blender Scene"
    bl_parent_id = "FCLOUDS_PT_render"

    def draw(self, context):
        sfc = context.scene.fclouds
        layout = self.layout
        layout.use_property_split = True
        layout.prop(sfc, "base_scene")
        layout.prop(sfc, "use_occluders")
        layout.operator("fclouds.setup_compositing", icon="NODE_COMPOSITING")


class FCLOUDS_UL_layers(bpy.types.UIList):
    bl_idname = "FCLOUDS_UL_layers"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.prop(item, "altitude", text="", emboss=False)
        row.prop(item, "color", text="")
        row.prop(item, "attenuation", text="")


class FCLOUDS_PT_atmosphere(bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_atmosphere"
    bl_label = "Cloud Atmosphere"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "world"

    @classmethod
    def poll(cls, context):
        return context.engine == ENGINE_ID

    def draw(self, context):
        sfc = context.scene.fclouds
        layout = self.layout
        layout.use_property_split = True
        layout.prop(sfc, "use_fog")
        col = layout.column()
        col.active = sfc.use_fog
        col.prop(sfc, "fog_type")
        col.prop(sfc, "fog_color")
        if sfc.fog_type == "LINEAR":
            col.prop(sfc, "fog_start")
            col.prop(sfc, "fog_end")
        else:
            col.prop(sfc, "fog_density")
        layout.separator()
        layout.prop(sfc, "use_layers")
        row = layout.row()
        row.active = sfc.use_layers
        row.template_list("FCLOUDS_UL_layers", "", sfc, "layers", sfc, "layer_index", rows=3)
        ops = row.column(align=True)
        ops.operator("fclouds.layer_add", text="", icon="ADD")
        ops.operator("fclouds.layer_remove", text="", icon="REMOVE")


class FCLOUDS_PT_world_color(bpy.types.Panel):
    bl_idname = "FCLOUDS_PT_world_color"
    bl_label = "Background"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "world"

    @classmethod
    def poll(cls, context):
        return context.engine == ENGINE_ID and context.world is not None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(context.world, "color", text="Sky Colour")
        layout.label(text="A Background node's colour × strength wins when it is used")


classes = (FCLOUDS_UL_perturbations, FCLOUDS_PT_object, FCLOUDS_PT_object_material,
           FCLOUDS_PT_view3d, FCLOUDS_PT_view3d_add, FCLOUDS_PT_render, FCLOUDS_PT_compositing,
           FCLOUDS_UL_layers, FCLOUDS_PT_atmosphere, FCLOUDS_PT_world_color)
register, unregister = bpy.utils.register_classes_factory(classes)
