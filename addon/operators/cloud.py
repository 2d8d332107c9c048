# SPDX-License-Identifier: GPL-3.0-or-later
"""Adding clouds, primitives and perturbations."""
import math
import random

import bpy
from bpy.props import EnumProperty, FloatProperty, FloatVectorProperty, IntProperty
from mathutils import Matrix, Vector

from .. import proxy
from ..properties import PRIMITIVES, UNBOUNDED
from ..sync import export as ex

DEFAULT_BOUNDS = {
    "CYLINDER": ((-1.5, -1.5, -2.0), (1.5, 1.5, 2.0)),
    "CONE": ((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0)),
    "PARABOLOID": ((-2.0, -2.0, 0.0), (2.0, 2.0, 3.0)),
    "HYPERBOLOID": ((-3.0, -3.0, -2.0), (3.0, 3.0, 2.0)),
    "PLANE": ((-2.0, -2.0, -1.0), (2.0, 2.0, 0.0)),
    "GENERAL": ((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0)),
}


def new_cloud_object(context, name="Cloud", primitive="ELLIPSOID", location=None):
    me = bpy.data.meshes.new(name + "_proxy")
    ob = bpy.data.objects.new(name, me)
    (context.collection or context.scene.collection).objects.link(ob)
    fc = ob.fclouds
    fc.is_cloud = True
    fc.primitive = primitive
    if primitive in UNBOUNDED:
        fc.use_bounds = True
        lo, hi = DEFAULT_BOUNDS[primitive]
        fc.bounds_min, fc.bounds_max = lo, hi
        if primitive in ("CYLINDER", "CONE", "PARABOLOID"):
            fc.radii = (1.0, 1.0, 1.0)
        elif primitive == "HYPERBOLOID":
            fc.radii = (1.0, 1.0, 1.0)
    proxy.setup_proxy_object(ob)
    ob.location = location if location is not None else context.scene.cursor.location
    for o in context.selected_objects:
        o.select_set(False)
    ob.select_set(True)
    context.view_layer.objects.active = ob
    return ob


def new_perturbation(context, cloud, center=(0.0, 0.0, 0.0), radii=(0.5, 0.5, 0.5),
                     amplitude=-1.0, name=None):
    emp = bpy.data.objects.new(name or f"{cloud.name}.bump", None)
    emp.empty_display_type = "SPHERE"
    emp.empty_display_size = 1.0
    colls = cloud.users_collection or (context.scene.collection,)
    colls[0].objects.link(emp)
    emp.parent = cloud
    emp.matrix_parent_inverse = Matrix.Identity(4)
    emp.location = center
    emp.scale = radii
    emp.fclouds.is_perturbation = True
    emp.fclouds.perturbation_amplitude = amplitude
    return emp


def _active_cloud(context):
    ob = context.active_object
    if ob is None:
        return None
    if ex.is_cloud(ob):
        return ob
    if ex.is_perturbation(ob) and ob.parent is not None and ex.is_cloud(ob.parent):
        return ob.parent
    return None


def _safe_proxy(op, ob):
    try:
        proxy.update_proxy(ob, force=True)
    except Exception as e:  # noqa: BLE001 - bad values: report, keep the object
        op.report({"WARNING"}, f"Proxy of '{ob.name}' not built: {e}")


class FCLOUDS_OT_add_cloud(bpy.types.Operator):
    """Add a cumulus cloud: an ellipsoid with seeded perturbation bumps"""
    bl_idname = "fclouds.add_cloud"
    bl_label = "Cumulus Cloud"
    bl_options = {"REGISTER", "UNDO"}

    seed: IntProperty(name="Seed", default=1, min=0,
                      description="Random seed of the bump layout (another seed, another cloud)")
    bumps: IntProperty(name="Bumps", default=12, min=0, max=64,
                       description="Number of perturbation bumps on the cloud")
    size: FloatVectorProperty(name="Size", size=3, default=(2.0, 1.5, 1.0), min=0.01,
                              subtype="XYZ_LENGTH",
                              description="Radii of the base ellipsoid")
    location: FloatVectorProperty(name="Location", size=3, subtype="TRANSLATION",
                                  description="Where to place the cloud")

    def invoke(self, context, event):
        self.location = context.scene.cursor.location
        return self.execute(context)

    def execute(self, context):
        ob = new_cloud_object(context, "Cloud", "ELLIPSOID", location=Vector(self.location))
        a, b, c = self.size
        ob.fclouds.radii = (a, b, c)
        rng = random.Random(self.seed)
        for i in range(self.bumps):
            if i == self.bumps - 1 and self.bumps >= 4:
                # a flattening dent at the base (cumulus have flat bottoms)
                new_perturbation(context, ob, (0.0, 0.0, -1.15 * c), (1.3 * a, 1.3 * b, 0.6 * c),
                                 amplitude=2.0, name=f"{ob.name}.base")
                continue
            # points on the upper part of the ellipsoid
            phi = rng.uniform(0.0, 2.0 * math.pi)
            cz = rng.uniform(-0.1, 0.95)
            sr = math.sqrt(max(0.0, 1.0 - cz * cz))
            centre = (a * sr * math.cos(phi) * 0.85, b * sr * math.sin(phi) * 0.85, c * cz * 0.8)
            r = rng.uniform(0.45, 0.9) * min(a, b, c) * 1.1
            radii = (r * rng.uniform(0.9, 1.2), r * rng.uniform(0.9, 1.2), r)
            new_perturbation(context, ob, centre, radii, amplitude=-rng.uniform(0.6, 1.4),
                             name=f"{ob.name}.bump.{i:03d}")
        context.view_layer.objects.active = ob
        ob.select_set(True)
        _safe_proxy(self, ob)
        return {"FINISHED"}


class FCLOUDS_OT_add_primitive(bpy.types.Operator):
    """Add a functional object with a base quadric primitive (unbounded ones get a box)"""
    bl_idname = "fclouds.add_primitive"
    bl_label = "Functional Primitive"
    bl_options = {"REGISTER", "UNDO"}

    primitive: EnumProperty(name="Primitive", items=PRIMITIVES, default="ELLIPSOID",
                            description="Base quadric of the new object")
    location: FloatVectorProperty(name="Location", size=3, subtype="TRANSLATION",
                                  description="Where to place the object")

    def invoke(self, context, event):
        self.location = context.scene.cursor.location
        return self.execute(context)

    def execute(self, context):
        label = dict((p[0], p[1]) for p in PRIMITIVES)[self.primitive]
        ob = new_cloud_object(context, label.replace(" ", ""), self.primitive,
                              location=Vector(self.location))
        _safe_proxy(self, ob)
        return {"FINISHED"}


class FCLOUDS_OT_add_perturbation(bpy.types.Operator):
    """Add a perturbation (a SPHERE empty child) to the active cloud"""
    bl_idname = "fclouds.add_perturbation"
    bl_label = "Add Perturbation"
    bl_options = {"REGISTER", "UNDO"}

    amplitude: FloatProperty(name="Amplitude", default=-1.0,
                             description="f of the new perturbation (negative grows the cloud)")
    radius: FloatProperty(name="Radius", default=0.6, min=0.001,
                          description="Radius of the new perturbation")
    center: FloatVectorProperty(name="Center", size=3, default=(0.0, 0.0, 1.0),
                                subtype="TRANSLATION",
                                description="Centre in the cloud's object space")

    @classmethod
    def poll(cls, context):
        return _active_cloud(context) is not None

    def execute(self, context):
        cloud = _active_cloud(context)
        emp = new_perturbation(context, cloud, tuple(self.center), (self.radius,) * 3,
                               self.amplitude)
        kids = ex.perturbation_children(cloud)
        cloud.fclouds.perturbation_index = kids.index(emp)
        _safe_proxy(self, cloud)
        return {"FINISHED"}


class FCLOUDS_OT_remove_perturbation(bpy.types.Operator):
    """Remove the active perturbation of the active cloud"""
    bl_idname = "fclouds.remove_perturbation"
    bl_label = "Remove Perturbation"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Index", default=-1,
                       description="Perturbation to remove (-1: the list's active one)")

    @classmethod
    def poll(cls, context):
        c = _active_cloud(context)
        return c is not None and len(ex.perturbation_children(c)) > 0

    def execute(self, context):
        cloud = _active_cloud(context)
        kids = ex.perturbation_children(cloud)
        i = self.index if self.index >= 0 else cloud.fclouds.perturbation_index
        if not 0 <= i < len(kids):
            self.report({"ERROR"}, f"No perturbation {i} on '{cloud.name}'")
            return {"CANCELLED"}
        bpy.data.objects.remove(kids[i], do_unlink=True)
        cloud.fclouds.perturbation_index = max(0, min(i, len(kids) - 2))
        _safe_proxy(self, cloud)
        return {"FINISHED"}


class FCLOUDS_OT_select_perturbation(bpy.types.Operator):
    """Select the active perturbation (to move/scale/rotate it in the viewport)"""
    bl_idname = "fclouds.select_perturbation"
    bl_label = "Select Perturbation"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Index", default=-1,
                       description="Perturbation to select (-1: the list's active one)")

    @classmethod
    def poll(cls, context):
        c = _active_cloud(context)
        return c is not None and len(ex.perturbation_children(c)) > 0

    def execute(self, context):
        cloud = _active_cloud(context)
        kids = ex.perturbation_children(cloud)
        i = self.index if self.index >= 0 else cloud.fclouds.perturbation_index
        if not 0 <= i < len(kids):
            self.report({"ERROR"}, f"No perturbation {i} on '{cloud.name}'")
            return {"CANCELLED"}
        for o in context.selected_objects:
            o.select_set(False)
        kid = kids[i]
        if kid.hide_get():
            kid.hide_set(False)
        kid.select_set(True)
        context.view_layer.objects.active = kid
        return {"FINISHED"}


class FCLOUDS_OT_update_proxy(bpy.types.Operator):
    """Rebuild the viewport proxy mesh of the selected clouds at full resolution"""
    bl_idname = "fclouds.update_proxy"
    bl_label = "Update Proxy"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return any(ex.is_cloud(o) for o in (context.selected_objects or [])) or \
            _active_cloud(context) is not None

    def execute(self, context):
        clouds = {o.name: o for o in context.selected_objects if ex.is_cloud(o)}
        c = _active_cloud(context)
        if c is not None:
            clouds[c.name] = c
        bad = 0
        for ob in clouds.values():
            try:
                proxy.update_proxy(ob, force=True)
            except Exception as e:  # noqa: BLE001
                bad += 1
                self.report({"ERROR"}, f"'{ob.name}': {e}")
        return {"CANCELLED"} if bad == len(clouds) and bad else {"FINISHED"}


class VIEW3D_MT_fclouds_add(bpy.types.Menu):
    bl_idname = "VIEW3D_MT_fclouds_add"
    bl_label = "Functional Cloud"

    def draw(self, context):
        layout = self.layout
        layout.operator_context = "INVOKE_REGION_WIN"
        layout.operator("fclouds.add_cloud", icon="OUTLINER_DATA_VOLUME")
        layout.separator()
        for ident, name, _desc, icon, _n in PRIMITIVES:
            layout.operator("fclouds.add_primitive", text=name, icon=icon).primitive = ident


def _add_menu(self, context):
    self.layout.menu(VIEW3D_MT_fclouds_add.bl_idname, icon="OUTLINER_DATA_VOLUME")


classes = (FCLOUDS_OT_add_cloud, FCLOUDS_OT_add_primitive, FCLOUDS_OT_add_perturbation,
           FCLOUDS_OT_remove_perturbation, FCLOUDS_OT_select_perturbation,
           FCLOUDS_OT_update_proxy, VIEW3D_MT_fclouds_add)
_reg, _unreg = bpy.utils.register_classes_factory(classes)


def register():
    _reg()
    bpy.types.VIEW3D_MT_add.append(_add_menu)


def unregister():
    bpy.types.VIEW3D_MT_add.remove(_add_menu)
    _unreg()
