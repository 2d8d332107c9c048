# SPDX-License-Identifier: GPL-3.0-or-later
"""Adding clouds, primitives and perturbations."""
import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty, IntProperty
from mathutils import Matrix, Vector

from .. import generators, proxy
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
    return ex.cloud_of(context.active_object)


def _safe_proxy(op, ob):
    try:
        proxy.update_proxy(ob, force=True)
    except Exception as e:  # noqa: BLE001 - bad values: report, keep the object
        op.report({"WARNING"}, f"Proxy of '{ob.name}' not built: {e}")


def apply_spec(context, ob, spec):
    """Make ``ob`` the cloud of a generator spec (generators.generate): base quadric, bounds,
    material, perturbation children (old ones removed) and, for a fog bank, the scene's
    layered atmosphere. Records the generator parameters on the object for Regenerate."""
    fc = ob.fclouds
    for kid in ex.perturbation_children(ob):
        bpy.data.objects.remove(kid, do_unlink=True)
    fc.primitive = spec["primitive"]["type"].upper()
    fc.radii = spec["primitive"]["radii"]
    if spec["bounds"]:
        fc.use_bounds = True
        fc.bounds_min, fc.bounds_max = spec["bounds"]["min"], spec["bounds"]["max"]
    else:
        fc.use_bounds = False
    for k, v in (spec["material"] or {}).items():
        setattr(fc, k, v)
    for p in spec["perturbations"]:
        emp = new_perturbation(context, ob, tuple(p["center"]), tuple(p["radii"]),
                               amplitude=p["amplitude"], name=f"{ob.name}.{p['name']}")
        if p["rotation_z"]:
            emp.rotation_euler = (0.0, 0.0, p["rotation_z"])
    fc.perturbation_index = 0
    atm = spec.get("atmosphere")
    if atm and atm.get("layers"):
        sfc = context.scene.fclouds
        sfc.layers.clear()
        z0 = ob.matrix_world.translation.z if ob.parent is None else 0.0
        for la in atm["layers"]:
            item = sfc.layers.add()
            item.altitude = la["altitude"] + z0
            item.color = la["color"]
            item.attenuation = la["attenuation"]
        sfc.layer_index = 0
        sfc.use_layers = True
    fc.generator_kind = spec["kind"]
    fc.generator_seed = spec["seed"]
    if spec["kind"] != "CLASSIC":
        fc.generator_size = spec["size"]


def _spec_from(kind, seed, size, bumps, dims):
    return generators.generate(kind, seed=seed, size=size, bumps=bumps, dims=tuple(dims))


KIND_ITEMS = [(k, n, d) for k, n, d in generators.KINDS]


def _draw_generator_props(op, layout):
    layout.prop(op, "kind")
    layout.prop(op, "seed")
    if op.kind == "CLASSIC":
        layout.prop(op, "bumps")
        layout.prop(op, "size")
    else:
        layout.prop(op, "scale")


class FCLOUDS_OT_add_cloud(bpy.types.Operator):
    """Add a generated cloud (cumulus, stratus, cirrus, fog bank, smoke) from a seed"""
    bl_idname = "fclouds.add_cloud"
    bl_label = "Cloud"
    bl_options = {"REGISTER", "UNDO"}

    kind: EnumProperty(name="Kind", items=KIND_ITEMS, default="CLASSIC",
                       description="Kind of cloud to generate")
    seed: IntProperty(name="Seed", default=1, min=0,
                      description="Random seed of the layout (another seed, another cloud)")
    scale: FloatProperty(name="Size", default=2.0, min=0.001, soft_max=1000.0, unit="LENGTH",
                         description="Horizontal radius of the cloud's base (all kinds but "
                                     "Cumulus Classic)")
    bumps: IntProperty(name="Bumps", default=12, min=0, max=64,
                       description="Number of perturbation bumps (Cumulus Classic)")
    size: FloatVectorProperty(name="Radii", size=3, default=(2.0, 1.5, 1.0), min=0.01,
                              subtype="XYZ_LENGTH",
                              description="Radii of the base ellipsoid (Cumulus Classic)")
    location: FloatVectorProperty(name="Location", size=3, subtype="TRANSLATION",
                                  description="Where to place the cloud")

    def invoke(self, context, event):
        self.location = context.scene.cursor.location
        return self.execute(context)

    def draw(self, context):
        _draw_generator_props(self, self.layout)
        self.layout.prop(self, "location")

    def execute(self, context):
        try:
            spec = _spec_from(self.kind, self.seed, self.scale, self.bumps, self.size)
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        name = "Cloud" if self.kind == "CLASSIC" else \
            dict((k, n) for k, n, _d in generators.KINDS)[self.kind].replace(" ", "")
        ob = new_cloud_object(context, name, "ELLIPSOID", location=Vector(self.location))
        apply_spec(context, ob, spec)
        ob.fclouds.generator_bumps = self.bumps
        ob.fclouds.generator_dims = self.size
        context.view_layer.objects.active = ob
        ob.select_set(True)
        _safe_proxy(self, ob)
        return {"FINISHED"}


class FCLOUDS_OT_regenerate_cloud(bpy.types.Operator):
    """Rebuild the active generated cloud in place from its stored generator parameters
    (change the seed or size here or in the cloud's Generator panel)"""
    bl_idname = "fclouds.regenerate_cloud"
    bl_label = "Regenerate Cloud"
    bl_options = {"REGISTER", "UNDO"}

    kind: EnumProperty(name="Kind", items=KIND_ITEMS, default="CLASSIC",
                       description="Kind of cloud to generate")
    seed: IntProperty(name="Seed", default=1, min=0, description="Random seed of the layout")
    scale: FloatProperty(name="Size", default=2.0, min=0.001, soft_max=1000.0, unit="LENGTH",
                         description="Horizontal radius of the cloud's base")
    bumps: IntProperty(name="Bumps", default=12, min=0, max=64,
                       description="Number of bumps (Cumulus Classic)")
    size: FloatVectorProperty(name="Radii", size=3, default=(2.0, 1.5, 1.0), min=0.01,
                              subtype="XYZ_LENGTH",
                              description="Radii of the base ellipsoid (Cumulus Classic)")
    use_stored: BoolProperty(name="From Object", default=True, options={"SKIP_SAVE"},
                             description="Take kind, seed and size from the object's stored "
                                         "generator parameters (off: use the values above)")

    @classmethod
    def poll(cls, context):
        c = _active_cloud(context)
        return c is not None and c.fclouds.generator_kind != "NONE"

    def invoke(self, context, event):
        return self.execute(context)

    def draw(self, context):
        _draw_generator_props(self, self.layout)

    def execute(self, context):
        ob = _active_cloud(context)
        fc = ob.fclouds
        if self.use_stored:
            self.kind, self.seed = fc.generator_kind, fc.generator_seed
            self.scale, self.bumps, self.size = fc.generator_size, fc.generator_bumps, \
                fc.generator_dims
            self.use_stored = False      # the redo panel edits the values from now on
        try:
            spec = _spec_from(self.kind, self.seed, self.scale, self.bumps, self.size)
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        apply_spec(context, ob, spec)
        fc.generator_bumps, fc.generator_dims = self.bumps, self.size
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


class _ActivePerturbation:
    """Shared by the operators that act on one perturbation of the active cloud."""
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Index", default=-1,
                       description="Perturbation to act on (-1: the list's active one)")

    @classmethod
    def poll(cls, context):
        c = _active_cloud(context)
        return c is not None and len(ex.perturbation_children(c)) > 0

    def target(self, context):
        """(cloud, its perturbation children, index), or None after reporting a bad index."""
        cloud = _active_cloud(context)
        kids = ex.perturbation_children(cloud)
        i = self.index if self.index >= 0 else cloud.fclouds.perturbation_index
        if not 0 <= i < len(kids):
            self.report({"ERROR"}, f"No perturbation {i} on '{cloud.name}'")
            return None
        return cloud, kids, i


class FCLOUDS_OT_remove_perturbation(_ActivePerturbation, bpy.types.Operator):
    """Remove the active perturbation of the active cloud"""
    bl_idname = "fclouds.remove_perturbation"
    bl_label = "Remove Perturbation"

    def execute(self, context):
        t = self.target(context)
        if t is None:
            return {"CANCELLED"}
        cloud, kids, i = t
        bpy.data.objects.remove(kids[i], do_unlink=True)
        cloud.fclouds.perturbation_index = max(0, min(i, len(kids) - 2))
        _safe_proxy(self, cloud)
        return {"FINISHED"}


class FCLOUDS_OT_select_perturbation(_ActivePerturbation, bpy.types.Operator):
    """Select the active perturbation (to move/scale/rotate it in the viewport)"""
    bl_idname = "fclouds.select_perturbation"
    bl_label = "Select Perturbation"

    def execute(self, context):
        t = self.target(context)
        if t is None:
            return {"CANCELLED"}
        cloud, kids, i = t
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
        for ident, name, _desc in generators.KINDS:
            layout.operator("fclouds.add_cloud", text=name,
                            icon="OUTLINER_DATA_VOLUME").kind = ident
        layout.separator()
        for ident, name, _desc, icon, _n in PRIMITIVES:
            layout.operator("fclouds.add_primitive", text=name, icon=icon).primitive = ident


def _add_menu(self, context):
    self.layout.menu(VIEW3D_MT_fclouds_add.bl_idname, icon="OUTLINER_DATA_VOLUME")


classes = (FCLOUDS_OT_add_cloud, FCLOUDS_OT_regenerate_cloud, FCLOUDS_OT_add_primitive, FCLOUDS_OT_add_perturbation,
           FCLOUDS_OT_remove_perturbation, FCLOUDS_OT_select_perturbation,
           FCLOUDS_OT_update_proxy, VIEW3D_MT_fclouds_add)
_reg, _unreg = bpy.utils.register_classes_factory(classes)


def register():
    _reg()
    bpy.types.VIEW3D_MT_add.append(_add_menu)


def unregister():
    bpy.types.VIEW3D_MT_add.remove(_add_menu)
    _unreg()
