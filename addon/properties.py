# SPDX-License-Identifier: GPL-3.0-or-later
"""Properties stored in .blend files: ``Object.fclouds`` and ``Scene.fclouds``.

A cloud is an object (normally a mesh whose data is the viewport proxy) with
``fclouds.is_cloud``; its base quadric, bounds and material are properties here. Its
perturbations are CHILD objects (Empties, display type SPHERE) with ``fclouds.is_perturbation``:
the child's transform relative to the cloud (times its empty display size) maps the unit sphere
onto the perturbation ellipsoid, ``fclouds.perturbation_amplitude`` is f_i.

All properties keep the default ``ANIMATABLE`` option, so they can be keyframed and driven.
"""
import bpy
from .generators import KINDS
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)

PRIMITIVES = (
    ("ELLIPSOID", "Ellipsoid", "x²/a² + y²/b² + z²/c² ≤ 1: a bounded blob, the usual cloud base", "MESH_UVSPHERE", 0),
    ("CYLINDER", "Cylinder", "Elliptic cylinder along local Z (unbounded: needs bounds)", "MESH_CYLINDER", 1),
    ("CONE", "Cone", "Elliptic double cone along local Z (unbounded: needs bounds)", "MESH_CONE", 2),
    ("PARABOLOID", "Paraboloid", "Elliptic paraboloid opening along +Z (unbounded: needs bounds)", "SPHERECURVE", 3),
    ("HYPERBOLOID", "Hyperboloid", "Hyperboloid of one or two sheets along Z (unbounded: needs bounds)", "MOD_SCREW", 4),
    ("PLANE", "Plane", "Half-space below a plane (unbounded: needs bounds)", "MESH_PLANE", 5),
    ("GENERAL", "General Quadric", "Any quadric given by its 10 coefficients (needs bounds unless it is bounded)", "MESH_ICOSPHERE", 6),
)
UNBOUNDED = {"CYLINDER", "CONE", "PARABOLOID", "HYPERBOLOID", "PLANE", "GENERAL"}

QUALITY_PRESETS = {
    # name: (tolerance, samples_per_pixel, transmittance_epsilon)
    "PREVIEW": (0.02, 1, 0.01),
    "FINAL": (0.005, 4, 0.002),
    "REFERENCE": (0.001, 16, 0.0005),
}

COEFF_NAMES = ("xx", "yy", "zz", "xy", "xz", "yz", "x", "y", "z", "c")


def _apply_quality_preset(self, context):
    values = QUALITY_PRESETS.get(self.quality_preset)
    if values is None:
        return
    self.tolerance, self.samples_per_pixel, self.transmittance_epsilon = values


class FCLOUDS_PG_object(bpy.types.PropertyGroup):
    # ---- role ---------------------------------------------------------------------------------
    is_cloud: BoolProperty(
        name="Functional Cloud",
        description="This object is a Functional Clouds object: rendered from its function, "
                    "not its mesh (the mesh is only a viewport proxy)",
        default=False)
    is_perturbation: BoolProperty(
        name="Perturbation",
        description="This object (a child of a cloud) is a perturbation f·max(Q,0)³ of its "
                    "parent cloud; its transform gives the ellipsoid Q",
        default=False)
    perturbation_amplitude: FloatProperty(
        name="Amplitude",
        description="Amplitude f of this perturbation: negative values grow the cloud (a bump), "
                    "positive values carve it (a dent)",
        default=-1.0, soft_min=-20.0, soft_max=20.0, step=10)

    # ---- base quadric -------------------------------------------------------------------------
    primitive: EnumProperty(
        name="Primitive", items=PRIMITIVES, default="ELLIPSOID",
        description="Base quadric Q₀ of the cloud function (inside where F ≤ 0)")
    radii: FloatVectorProperty(
        name="Radii", size=3, default=(2.0, 1.5, 1.0), min=0.0, soft_min=0.01, soft_max=100.0,
        subtype="XYZ_LENGTH", unit="LENGTH",
        description="Semi-axes a, b, c of the primitive in object space (cylinder, cone and "
                    "paraboloid use a and b; must be > 0)")
    sheets: EnumProperty(
        name="Sheets", default="1",
        items=(("1", "One Sheet", "Hyperboloid of one sheet (a waisted tube)"),
               ("2", "Two Sheets", "Hyperboloid of two sheets (two opposite bowls)")),
        description="Number of sheets of the hyperboloid")
    plane_normal: FloatVectorProperty(
        name="Normal", size=3, default=(0.0, 0.0, 1.0), subtype="DIRECTION",
        description="Outward normal of the plane in object space (inside is the side against "
                    "the normal)")
    plane_offset: FloatProperty(
        name="Offset", default=0.0, soft_min=-100.0, soft_max=100.0, unit="LENGTH",
        description="Signed distance of the plane from the object origin along its normal")
    coefficients: FloatVectorProperty(
        name="Coefficients", size=10,
        default=(1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0),
        description="General quadric xx·x² + yy·y² + zz·z² + xy·xy + xz·xz + yz·yz + x·x + y·y "
                    "+ z·z + c in object space (inside where ≤ 0)")

    # ---- bounds -------------------------------------------------------------------------------
    use_bounds: BoolProperty(
        name="Bounds", default=False,
        description="Clip the cloud to an object-space box (required for unbounded primitives)")
    bounds_min: FloatVectorProperty(
        name="Min", size=3, default=(-2.0, -2.0, -2.0), subtype="XYZ", unit="LENGTH",
        description="Lower corner of the clipping box in object space")
    bounds_max: FloatVectorProperty(
        name="Max", size=3, default=(2.0, 2.0, 2.0), subtype="XYZ", unit="LENGTH",
        description="Upper corner of the clipping box in object space")

    # ---- material -----------------------------------------------------------------------------
    material_type: EnumProperty(
        name="Material", default="VOLUME",
        items=(("VOLUME", "Volume", "Participating medium filled with a density texture"),
               ("SURFACE", "Surface", "Opaque shaded surface F = 0 (for debugging shapes)")),
        description="How the inside of the function is rendered")
    density: FloatProperty(
        name="Density", default=1.0, min=0.0, soft_max=50.0,
        description="Extinction coefficient σ₀ (per scene unit) deep inside the cloud")
    edge: FloatProperty(
        name="Edge", default=0.2, min=0.0, soft_max=5.0,
        description="Width w of the soft edge: density ramps from 0 at F = 0 to full at F = −w")
    albedo: FloatVectorProperty(
        name="Albedo", size=3, subtype="COLOR", default=(0.9, 0.9, 0.9), min=0.0, max=1.0,
        description="Single-scattering albedo: fraction of extinguished light that is scattered")
    emission: FloatVectorProperty(
        name="Emission", size=3, subtype="COLOR", default=(0.0, 0.0, 0.0), min=0.0,
        soft_max=10.0, description="Emitted radiance per unit density (glowing clouds)")
    phase_g: FloatProperty(
        name="Anisotropy", default=0.6, min=-0.99, max=0.99,
        description="Henyey–Greenstein g of the forward lobe (0 isotropic, > 0 forward)")
    phase_g2: FloatProperty(
        name="Back Anisotropy", default=-0.3, min=-0.99, max=0.99,
        description="Henyey–Greenstein g of the second (usually backward) lobe")
    phase_blend: FloatProperty(
        name="Lobe Blend", default=0.2, min=0.0, max=1.0, subtype="FACTOR",
        description="Weight of the second lobe in the phase function (0 = first lobe only)")
    texture_type: EnumProperty(
        name="Texture", default="NOISE",
        items=(("NONE", "None", "Uniform density"),
               ("NOISE", "Noise", "Procedural tileable fractal noise"),
               ("GRID", "Grid File", "Density grid from a .npy file")),
        description="Density texture filling the cloud")
    texture_mode: EnumProperty(
        name="Texture Mode", default="PROPORTIONAL",
        items=(("PROPORTIONAL", "Proportional", "Density is σ₀ × texture"),
               ("INVERSE", "Inverse", "Texture erodes the edge: denser where the texture is low")),
        description="How the texture modulates the density")
    noise_seed: IntProperty(name="Seed", default=0, min=0,
                            description="Seed of the procedural noise (different patterns)")
    noise_frequency: FloatProperty(name="Frequency", default=1.0, min=0.0, soft_max=20.0,
                                   description="Base frequency of the noise (cycles per unit)")
    noise_octaves: IntProperty(name="Octaves", default=4, min=1, max=12,
                               description="Number of fractal octaves (more = finer detail)")
    noise_gain: FloatProperty(name="Gain", default=0.5, min=0.0, max=1.0,
                              description="Amplitude ratio between successive octaves")
    noise_lacunarity: FloatProperty(name="Lacunarity", default=2.0, min=1.0, soft_max=4.0,
                                    description="Frequency ratio between successive octaves")
    noise_offset: FloatVectorProperty(name="Offset", size=3, default=(0.0, 0.0, 0.0),
                                      subtype="TRANSLATION",
                                      description="Offset of the noise in texture space "
                                                  "(animate it to make the cloud boil)")
    noise_stretch: FloatVectorProperty(name="Stretch", size=3, default=(1.0, 1.0, 1.0),
                                       min=0.01, soft_max=20.0, subtype="XYZ",
                                       description="Noise features are this many times longer "
                                                   "along each local axis (fibres, streaks)")
    noise_resolution: IntProperty(name="Resolution", default=64, min=8, soft_max=256, max=512,
                                  description="Size of the baked periodic noise grid (per side)")
    grid_file: StringProperty(name="Grid File", subtype="FILE_PATH", default="",
                              description="Path of a .npy density grid (// = relative to .blend)")
    grid_size: FloatVectorProperty(name="Grid Size", size=3, default=(4.0, 4.0, 4.0), min=0.0,
                                   subtype="XYZ_LENGTH",
                                   description="Object-space size covered by one tile of the grid")
    grid_wrap: EnumProperty(
        name="Wrap", default="REPEAT",
        items=(("REPEAT", "Repeat", "Tile the grid periodically"),
               ("CLAMP", "Clamp", "Extend the border values outside the grid")),
        description="How the grid is sampled outside its box")

    surface_color: FloatVectorProperty(name="Color", size=3, subtype="COLOR",
                                       default=(0.8, 0.8, 0.8), min=0.0, max=1.0,
                                       description="Diffuse colour of the surface material")
    surface_shading: EnumProperty(
        name="Shading", default="PHONG",
        items=(("FLAT", "Flat", "Constant colour"), ("PHONG", "Phong", "Phong illumination")),
        description="Shading model of the surface material")
    ambient: FloatProperty(name="Ambient", default=0.1, min=0.0, max=1.0,
                           description="Ambient reflection coefficient")
    diffuse: FloatProperty(name="Diffuse", default=0.8, min=0.0, max=1.0,
                           description="Diffuse reflection coefficient")
    specular: FloatProperty(name="Specular", default=0.2, min=0.0, max=1.0,
                            description="Specular reflection coefficient")
    shininess: FloatProperty(name="Shininess", default=20.0, min=1.0, soft_max=200.0,
                             description="Phong exponent (higher = smaller highlight)")

    # ---- animation ----------------------------------------------------------------------------
    wind: FloatVectorProperty(
        name="Wind", size=3, default=(0.0, 0.0, 0.0), subtype="VELOCITY", unit="VELOCITY",
        description="Wind velocity (world units per second, world axes): at scene time "
                    "t = frame / fps the density texture moves by wind·t through the cloud "
                    "and the perturbations drift by Drift × wind·t (applied at export)")
    wind_drift: FloatProperty(
        name="Drift", default=0.25, min=0.0, soft_max=1.0, subtype="FACTOR",
        description="Fraction of the wind displacement by which the perturbations (bulges) "
                    "drift relative to the base quadric (0: only the texture moves)")

    # ---- generator (set by Add ▸ Functional Cloud, read by Regenerate) ------------------------
    generator_kind: EnumProperty(
        name="Generator", default="NONE",
        items=[("NONE", "None", "Not made by a generator (Regenerate is unavailable)")]
        + [(k, n, d) for k, n, d in KINDS],
        description="Kind of cloud the generator built this object as")
    generator_seed: IntProperty(
        name="Seed", default=1, min=0,
        description="Seed of the generator's layout (another seed, another cloud of the kind)")
    generator_size: FloatProperty(
        name="Size", default=2.0, min=0.001, soft_max=1000.0, unit="LENGTH",
        description="Horizontal radius of the generated cloud's base (all lengths scale with "
                    "it; density and noise frequency scale inversely, keeping the look)")
    generator_bumps: IntProperty(
        name="Bumps", default=12, min=0, max=64,
        description="Number of bumps (Cumulus Classic only)")
    generator_dims: FloatVectorProperty(
        name="Radii", size=3, default=(2.0, 1.5, 1.0), min=0.01, subtype="XYZ_LENGTH",
        description="Radii of the base ellipsoid (Cumulus Classic only)")

    # ---- viewport proxy -----------------------------------------------------------------------
    proxy_resolution: IntProperty(
        name="Proxy Resolution", default=32, min=8, max=64,
        description="Grid cells per side used to polygonise the viewport proxy of F = 0")
    proxy_auto: BoolProperty(
        name="Auto Update Proxy", default=True,
        description="Rebuild the viewport proxy mesh whenever the cloud's definition changes")

    # ---- UI state -------------------------------------------------------------------------------
    roundtrip: StringProperty(
        name="Import Record", default="", options={"HIDDEN"},
        description="Exact values this object was imported from, reused on export while the "
                    "object is unchanged (keeps export/import/export identical)")
    perturbation_index: IntProperty(name="Active Perturbation", default=0, min=0,
                                    description="Index of the active perturbation in the list",
                                    options=set())


class FCLOUDS_PG_layer(bpy.types.PropertyGroup):
    altitude: FloatProperty(name="Altitude", default=0.0, unit="LENGTH",
                            description="World Z where this atmosphere layer begins")
    color: FloatVectorProperty(name="Color", size=3, subtype="COLOR", default=(0.6, 0.7, 0.9),
                               min=0.0, description="Colour of the in-scattered light of the layer")
    attenuation: FloatProperty(name="Attenuation", default=0.01, min=0.0, soft_max=1.0,
                               description="Extinction per unit length inside this layer")


class FCLOUDS_PG_scene(bpy.types.PropertyGroup):
    quality_preset: EnumProperty(
        name="Quality", default="PREVIEW", update=_apply_quality_preset,
        items=(("PREVIEW", "Preview", "Fast: tolerance 0.02, 1 sample per pixel"),
               ("FINAL", "Final", "Production: tolerance 0.005, 4 samples per pixel"),
               ("REFERENCE", "Reference", "Slow ground truth: tolerance 0.001, 16 samples"),
               ("CUSTOM", "Custom", "Values set by hand")),
        description="Preset for tolerance, samples and epsilon")
    tolerance: FloatProperty(
        name="Tolerance", default=0.02, min=1e-6, max=0.5, soft_min=1e-4, precision=4,
        description="Error tolerance of the adaptive integration (colour/transmittance units): "
                    "smaller is more accurate and slower")
    samples_per_pixel: IntProperty(
        name="Samples", default=1, min=1, soft_max=64, max=4096,
        description="Rays per pixel (antialiasing, jittered)")
    transmittance_epsilon: FloatProperty(
        name="Transmittance Epsilon", default=0.01, min=0.0, max=0.5, precision=4,
        description="A ray stops once its transmittance falls below this (early termination)")
    use_max_step: BoolProperty(
        name="Limit Step", default=False,
        description="Limit the integration step length inside volumes")
    max_step: FloatProperty(
        name="Max Step", default=0.5, min=1e-4, soft_max=10.0, unit="LENGTH",
        description="Longest integration step along a ray inside a volume (scene units)")
    jitter: BoolProperty(name="Jitter", default=True,
                         description="Jitter sample positions inside pixels")
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="Random seed of the sample jitter")
    adaptive_pixels: BoolProperty(
        name="Adaptive Pixels", default=True,
        description="At tolerance 0.02 or more with 1 sample per pixel, trace every second "
                    "pixel first and the others only where their traced neighbours disagree "
                    "(or the base scene's depth does)")
    use_multiple_scattering: BoolProperty(
        name="Multiple Scattering", default=False,
        description="Approximate light scattered more than once (Wrenninge octaves): brighter, "
                    "softer cloud interiors without path tracing")
    ms_octaves: IntProperty(
        name="Octaves", default=4, min=1, max=16,
        description="Number of scattering octaves (1 = single scattering)")
    ms_a: FloatProperty(name="Extinction Factor", default=0.5, min=0.0, max=1.0,
                        description="Octave k sees the light's extinction × a^k")
    ms_b: FloatProperty(name="Contribution Factor", default=0.5, min=0.0, max=1.0,
                        description="Octave k contributes × b^k")
    ms_c: FloatProperty(name="Eccentricity Factor", default=0.5, min=0.0, max=1.0,
                        description="Octave k scatters with the phase eccentricity × c^k")
    # the items' numbers are what a .blend file stores: the sizes keep theirs from before Auto
    leaf_tile: EnumProperty(
        name="Leaf Tile", default="AUTO",
        items=[("AUTO", "Auto", "32 px where adaptive pixels trace a lattice first (tolerance "
                "0.02 and looser, one sample a pixel), 16 px where every pixel is traced", 6)]
        + [(str(n), f"{n} px", f"Leaf cells of {n}×{n} pixels", k)
           for k, n in enumerate((1, 2, 4, 8, 16, 32))],
        description="Screen tile size (pixels) of subdivision leaf cells")
    ambient_strength: FloatProperty(
        name="Sky Ambient", default=1.0, min=0.0, soft_max=4.0,
        description="Ambient light on the clouds = world colour × this (0 disables it)")
    ambient_occlusion: BoolProperty(
        name="Ambient Occlusion", default=False,
        description="Attenuate the ambient light by the cloud's own density")

    # ---- atmosphere ---------------------------------------------------------------------------
    use_fog: BoolProperty(name="Fog", default=False,
                          description="Apply distance fog to everything the renderer draws")
    fog_type: EnumProperty(
        name="Fog Type", default="EXP",
        items=(("LINEAR", "Linear", "Fog grows linearly between Start and End"),
               ("EXP", "Exponential", "Transmittance exp(−density·d)"),
               ("EXP2", "Exponential²", "Transmittance exp(−(density·d)²)")),
        description="Fog falloff with distance")
    fog_color: FloatVectorProperty(name="Fog Color", size=3, subtype="COLOR",
                                   default=(0.7, 0.75, 0.8), min=0.0,
                                   description="Colour the scene fades to")
    fog_start: FloatProperty(name="Start", default=0.0, min=0.0, unit="LENGTH",
                             description="Distance where linear fog begins")
    fog_end: FloatProperty(name="End", default=100.0, min=0.0, unit="LENGTH",
                           description="Distance where linear fog is total")
    fog_density: FloatProperty(name="Density", default=0.02, min=0.0, soft_max=1.0,
                               description="Density of exponential fog per unit distance")
    use_layers: BoolProperty(name="Atmosphere Layers", default=False,
                             description="Layered atmosphere by altitude")
    layers: CollectionProperty(type=FCLOUDS_PG_layer, name="Layers",
                               description="Atmosphere layers, from low to high altitude")
    layer_index: IntProperty(name="Active Layer", default=0, min=0, options=set())

    # ---- compositing --------------------------------------------------------------------------
    base_scene: PointerProperty(
        type=bpy.types.Scene, name="Base Scene",
        description="Scene rendered by Cycles/EEVEE under the clouds (set up by Setup "
                    "Compositing)")
    use_occluders: BoolProperty(
        name="Depth Occlusion", default=True,
        description="Use the base scene's depth so geometry in front of or inside a cloud "
                    "hides the cloud behind it")


def _tag(self, context):
    """Tag the owning ID for the depsgraph: property sets from Python do not do it themselves
    (evaluated copies would keep stale values and the proxy handler would not run)."""
    try:
        self.id_data.update_tag()
    except (AttributeError, ReferenceError, TypeError):
        pass


def _chain(first):
    def update(self, context):
        first(self, context)
        _tag(self, context)
    return update


def _add_tagging(cls):
    for name, deferred in cls.__annotations__.items():
        kw = getattr(deferred, "keywords", None)
        if kw is None or deferred.function in (PointerProperty, CollectionProperty):
            continue
        if "options" in kw and "HIDDEN" in kw["options"]:
            continue
        kw["update"] = _chain(kw["update"]) if "update" in kw else _tag


for _cls in (FCLOUDS_PG_object, FCLOUDS_PG_layer, FCLOUDS_PG_scene):
    _add_tagging(_cls)

classes = (FCLOUDS_PG_object, FCLOUDS_PG_layer, FCLOUDS_PG_scene)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Object.fclouds = PointerProperty(type=FCLOUDS_PG_object, name="Functional Clouds")
    bpy.types.Scene.fclouds = PointerProperty(type=FCLOUDS_PG_scene, name="Functional Clouds")


def unregister():
    for t in (bpy.types.Scene, bpy.types.Object):
        if hasattr(t, "fclouds"):
            del t.fclouds
    _unregister()
