# SPDX-License-Identifier: GPL-3.0-or-later
"""Depsgraph -> scene description v1 (a plain JSON-able dict).

Reads the EVALUATED depsgraph: animated/driven property values and transforms of the frame.
Problems (zero radii, NaN from a driver, missing camera, ...) are collected as messages that
name the object and the property and raised together as :class:`SyncError`; nothing here
should ever raise anything else for bad user data.
"""
import json
import math
import os

import bpy
import numpy as np

from . import functions as fn

FORMAT = "functional-clouds"
VERSION = 1
UNBOUNDED = {"CYLINDER", "CONE", "PARABOLOID", "HYPERBOLOID", "PLANE"}


class SyncError(Exception):
    """Bad values in the Blender scene; ``problems`` is a list of readable messages."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))


class _Problems(list):
    def check(self, ok, msg):
        if not ok:
            self.append(msg)
        return ok


def _finite(values):
    try:
        return all(math.isfinite(float(v)) for v in values)
    except TypeError:
        return math.isfinite(float(values))


def _vec(v):
    return [float(x) for x in v]


def _mat(m):
    """4x4 row-major list of a mathutils.Matrix (or array)."""
    return [[float(m[i][j]) for j in range(4)] for i in range(4)]


def _np(m):
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], dtype=np.float64)


def is_cloud(ob):
    fc = getattr(ob, "fclouds", None)
    return fc is not None and fc.is_cloud and not fc.is_perturbation


def is_perturbation(ob):
    fc = getattr(ob, "fclouds", None)
    return fc is not None and fc.is_perturbation


def cloud_of(ob):
    """The cloud an object belongs to: itself if it is a cloud, its parent if it is one of a
    cloud's perturbations, else None."""
    if ob is None:
        return None
    if is_cloud(ob):
        return ob
    if is_perturbation(ob) and ob.parent is not None and is_cloud(ob.parent):
        return ob.parent
    return None


def _roundtrip(ob):
    fc = ob.original.fclouds if hasattr(ob, "original") else ob.fclouds
    if not fc.roundtrip:
        return {}
    try:
        return json.loads(fc.roundtrip)
    except ValueError:
        return {}


# --------------------------------------------------------------------------------------------
# clouds

def _label(ob):
    return f"Cloud '{ob.name}'"


def perturbation_children(cloud):
    """Original perturbation children of an (original) cloud, in a stable order (by name)."""
    return sorted((c for c in cloud.children if is_perturbation(c)), key=lambda c: c.name)


def relative_affine(child_eval, cloud_eval):
    """(4x4 float64) transform of a perturbation child relative to its cloud's object space.

    Uses the parent-space basis directly when the child is a plain object child of the cloud
    (exact for values set by the importer); otherwise the world matrices."""
    if (child_eval.parent is not None and child_eval.parent.name == cloud_eval.name
            and child_eval.parent_type == "OBJECT" and len(child_eval.constraints) == 0):
        M = _np(child_eval.matrix_parent_inverse) @ _np(child_eval.matrix_basis)
    else:
        M = np.linalg.inv(_np(cloud_eval.matrix_world)) @ _np(child_eval.matrix_world)
    if child_eval.type == "EMPTY":
        M[:3, :3] = M[:3, :3] * float(child_eval.empty_display_size)
    return M


def perturbation_dict(child_eval, cloud_eval, problems, drift=None):
    label = f"Perturbation '{child_eval.name}' of cloud '{cloud_eval.name}'"
    amp = child_eval.fclouds.perturbation_amplitude
    M = relative_affine(child_eval, cloud_eval)
    if drift is not None:
        M[:3, 3] += drift
    if not problems.check(_finite([amp]), f"{label}: fclouds.perturbation_amplitude is {amp} "
                                          "(must be a finite number)"):
        return None
    if not problems.check(np.all(np.isfinite(M)), f"{label}: its transform contains NaN/inf "
                                                   "(check drivers and keyframes)"):
        return None
    A = M[:3, :3]
    if not problems.check(abs(np.linalg.det(A)) > 1e-18,
                          f"{label}: its scale is zero on some axis (a perturbation needs three "
                          "non-zero radii)"):
        return None
    rt = _roundtrip(child_eval)
    key = [float(v) for v in M.ravel()] + [float(amp)]
    if rt.get("key") == key and "value" in rt:
        return rt["value"]
    return fn.perturbation_from_affine(A, M[:3, 3], amp)


def primitive_dict(fc, label, problems):
    kind = fc.primitive
    if kind in ("ELLIPSOID", "HYPERBOLOID", "CYLINDER", "CONE", "PARABOLOID"):
        n = 3 if kind in ("ELLIPSOID", "HYPERBOLOID") else 2
        radii = [float(v) for v in fc.radii[:n]]
        for i, r in enumerate(radii):
            problems.check(math.isfinite(r) and r > 0,
                           f"{label}: fclouds.radii[{i}] is {r:g} (radii must be finite and > 0)")
        d = {"type": kind.lower(), "radii": radii}
        if kind == "HYPERBOLOID":
            d["sheets"] = int(fc.sheets)
        return d
    if kind == "PLANE":
        n = _vec(fc.plane_normal)
        problems.check(_finite(n) and any(abs(v) > 0 for v in n),
                       f"{label}: fclouds.plane_normal is {n} (must be a finite non-zero vector)")
        problems.check(_finite([fc.plane_offset]),
                       f"{label}: fclouds.plane_offset is {fc.plane_offset} (must be finite)")
        return {"type": "plane", "normal": n, "offset": float(fc.plane_offset)}
    co = _vec(fc.coefficients)
    problems.check(_finite(co), f"{label}: fclouds.coefficients contain NaN/inf")
    return {"type": "general", "coefficients": dict(zip(fn.COEFF_NAMES, co))}


def _texture_dict(fc, label, problems, base_dir):
    if fc.texture_type == "NONE":
        return None
    if fc.texture_type == "NOISE":
        d = {"type": "noise", "seed": int(fc.noise_seed), "frequency": float(fc.noise_frequency),
             "octaves": int(fc.noise_octaves), "gain": float(fc.noise_gain),
             "lacunarity": float(fc.noise_lacunarity), "offset": _vec(fc.noise_offset),
             "stretch": _vec(fc.noise_stretch), "resolution": int(fc.noise_resolution)}
        problems.check(_finite([d["frequency"], d["gain"], d["lacunarity"]] + d["offset"] + d["stretch"]),
                       f"{label}: a noise texture parameter is NaN/inf")
        problems.check(d["frequency"] > 0, f"{label}: fclouds.noise_frequency must be > 0")
        problems.check(min(d["stretch"]) > 0, f"{label}: fclouds.noise_stretch must be > 0 on every axis")
        return d
    path = fc.grid_file
    if not problems.check(bool(path), f"{label}: fclouds.grid_file is empty (choose a .npy grid "
                                      "or set the texture to None/Noise)"):
        return None
    path = bpy.path.abspath(path)
    if base_dir:
        try:
            path = os.path.relpath(path, base_dir).replace(os.sep, "/")
        except ValueError:  # other drive on Windows
            pass
    size = _vec(fc.grid_size)
    for i, s in enumerate(size):
        problems.check(math.isfinite(s) and s > 0,
                       f"{label}: fclouds.grid_size[{i}] is {s:g} (must be > 0)")
    return {"type": "grid", "file": path, "size": size, "wrap": fc.grid_wrap.lower()}


def material_dict(fc, label, problems, base_dir=None):
    if fc.material_type == "SURFACE":
        d = {"type": "surface", "color": _vec(fc.surface_color),
             "shading": fc.surface_shading.lower(), "ambient": float(fc.ambient),
             "diffuse": float(fc.diffuse), "specular": float(fc.specular),
             "shininess": float(fc.shininess)}
        problems.check(_finite(d["color"] + [d["ambient"], d["diffuse"], d["specular"],
                                             d["shininess"]]),
                       f"{label}: a surface material value is NaN/inf")
        return d
    d = {"type": "volume", "density": float(fc.density), "edge": float(fc.edge),
         "albedo": _vec(fc.albedo), "emission": _vec(fc.emission),
         "texture": _texture_dict(fc, label, problems, base_dir),
         "texture_mode": fc.texture_mode.lower(), "phase_g": float(fc.phase_g),
         "phase_g2": float(fc.phase_g2), "phase_blend": float(fc.phase_blend)}
    for k in ("density", "edge", "phase_g", "phase_g2", "phase_blend"):
        problems.check(math.isfinite(d[k]), f"{label}: fclouds.{k} is {d[k]} (must be finite)")
    problems.check(not math.isfinite(d["density"]) or d["density"] >= 0,
                   f"{label}: fclouds.density is {d['density']:g} (must be ≥ 0)")
    problems.check(_finite(d["albedo"]), f"{label}: fclouds.albedo contains NaN/inf")
    problems.check(_finite(d["emission"]), f"{label}: fclouds.emission contains NaN/inf")
    return d


def scene_time(scene):
    """Scene time in seconds of the current (sub)frame: frame / fps (0 at frame 0)."""
    fps = scene.render.fps / (scene.render.fps_base or 1.0)
    return (scene.frame_current + scene.frame_subframe) / fps


def wind_displacement(fc, Mw, time):
    """Object-space displacement wind·time of a cloud (wind is in world axes), or None."""
    if time is None or not any(fc.wind):
        return None
    w = np.array([float(v) for v in fc.wind]) * float(time)
    try:
        return np.linalg.solve(Mw[:3, :3], w)
    except np.linalg.LinAlgError:
        return None


def cloud_dict(ob_eval, problems, base_dir=None, depsgraph=None, matrix_world=None, time=None,
               names=None):
    """Scene-format object of one evaluated cloud object (or an original one); ``names`` (a
    list, optional) receives the Blender names of its perturbations in their order.

    ``time`` (seconds) applies the cloud's wind: the texture moves by wind·time through the
    cloud (noise offset −= displacement, in object space) and the perturbations drift by
    wind_drift × displacement."""
    fc = ob_eval.fclouds
    label = _label(ob_eval)
    Mw = _np(ob_eval.matrix_world) if matrix_world is None else np.asarray(matrix_world)
    ok = problems.check(np.all(np.isfinite(Mw)),
                        f"{label}: its transform (matrix_world) contains NaN/inf")
    if ok:
        problems.check(abs(np.linalg.det(Mw[:3, :3])) > 1e-18,
                       f"{label}: its scale is zero on some axis")
    rt = _roundtrip(ob_eval)
    mw = _mat(Mw)
    if rt.get("matrix_key") == mw and "matrix_value" in rt:
        mw = rt["matrix_value"]
    d = {"name": ob_eval.name, "matrix_world": mw,
         "primitive": primitive_dict(fc, label, problems)}
    disp = wind_displacement(fc, Mw, time) if ok else None
    drift = None if disp is None or not problems.check(
        _finite(list(disp) + [fc.wind_drift]), f"{label}: fclouds.wind is NaN/inf") \
        else disp * float(fc.wind_drift)
    perts = []
    orig = ob_eval.original if hasattr(ob_eval, "original") else ob_eval
    for child in perturbation_children(orig):
        if depsgraph is not None:
            if child.hide_render:
                continue
            child_eval = child.evaluated_get(depsgraph)
        else:
            child_eval = child
        p = perturbation_dict(child_eval, ob_eval, problems, drift)
        if p is not None:
            perts.append(p)
            if names is not None:
                names.append(child.name)
    d["perturbations"] = perts
    if fc.use_bounds:
        lo, hi = _vec(fc.bounds_min), _vec(fc.bounds_max)
        problems.check(_finite(lo + hi), f"{label}: fclouds.bounds_min/max contain NaN/inf")
        for i in range(3):
            problems.check(not (lo[i] >= hi[i]),
                           f"{label}: bounds min[{i}] = {lo[i]:g} must be < max[{i}] = {hi[i]:g}")
        d["bounds"] = {"min": lo, "max": hi}
    elif fc.primitive in UNBOUNDED:
        problems.append(f"{label}: the {fc.primitive.lower()} primitive is unbounded; enable "
                        "fclouds.use_bounds (Bounds) and give a box")
    d["material"] = material_dict(fc, label, problems, base_dir)
    tex = d["material"].get("texture")
    if drift is not None and tex and tex["type"] == "noise":
        tex["offset"] = [float(o - v) for o, v in zip(tex["offset"], disp)]
    return d


# --------------------------------------------------------------------------------------------
# camera, lights, world, settings

def render_size(scene):
    r = scene.render
    return (max(1, r.resolution_x * r.resolution_percentage // 100),
            max(1, r.resolution_y * r.resolution_percentage // 100))


def camera_dict(scene, cam_eval, problems, width=None, height=None):
    if width is None:
        width, height = render_size(scene)
    if cam_eval is None:
        problems.append("Scene has no active camera (set Scene ▸ Camera)")
        return None
    label = f"Camera '{cam_eval.name}'"
    if cam_eval.type != "CAMERA":
        problems.append(f"{label}: the active camera object is not a camera")
        return None
    cd = cam_eval.data
    M = _np(cam_eval.matrix_world)
    problems.check(np.all(np.isfinite(M)), f"{label}: its transform contains NaN/inf")
    if cd.type == "PANO":
        problems.append(f"{label}: panoramic cameras are not supported (use perspective or "
                        "orthographic)")
        return None
    vals = [cd.lens, cd.sensor_width, cd.sensor_height, cd.ortho_scale, cd.shift_x, cd.shift_y,
            cd.clip_start, cd.clip_end]
    if not problems.check(_finite(vals), f"{label}: a lens/sensor/shift/clip value is NaN/inf"):
        return None
    fov, oh, shift = fn.camera_values(cd.type, cd.lens, cd.sensor_width, cd.sensor_height,
                                      cd.sensor_fit, cd.ortho_scale, cd.shift_x, cd.shift_y,
                                      width, height)
    raw = _mat(M)
    M = M.copy()
    # drop scale from the camera matrix (Blender cameras ignore object scale for rays)
    for j in range(3):
        n = np.linalg.norm(M[:3, j])
        if n > 0:
            M[:3, j] /= n
    d = {"type": "perspective" if cd.type == "PERSP" else "orthographic"}
    if fov is not None:
        d["fov_y_deg"] = fov
    else:
        d["ortho_height"] = oh
    rt = _roundtrip(cam_eval)
    mw = _mat(M)
    if rt.get("matrix_key") == raw and "matrix_value" in rt:
        mw = rt["matrix_value"]
    d.update({"matrix_world": mw, "width": int(width), "height": int(height),
              "near": float(cd.clip_start), "far": float(cd.clip_end), "shift": shift})
    return d


def world_color(world):
    """Background colour of a world: the Background node's colour × strength, else world.color."""
    if world is None:
        return [0.0, 0.0, 0.0]
    nt = getattr(world, "node_tree", None)
    if nt is not None and getattr(world, "use_nodes", True):
        out = next((n for n in nt.nodes if n.bl_idname == "ShaderNodeOutputWorld"
                    and n.is_active_output), None) or \
            next((n for n in nt.nodes if n.bl_idname == "ShaderNodeOutputWorld"), None)
        bg = None
        if out is not None and out.inputs["Surface"].is_linked:
            bg = out.inputs["Surface"].links[0].from_node
        if bg is not None and bg.bl_idname == "ShaderNodeBackground":
            col = bg.inputs["Color"].default_value
            strength = bg.inputs["Strength"].default_value
            return [float(col[i]) * float(strength) for i in range(3)]
    return [float(v) for v in world.color]


def lights_list(depsgraph, scene, background, problems):
    out = []
    sfc = scene.fclouds
    if sfc.ambient_strength > 0 and any(v > 0 for v in background):
        out.append({"type": "ambient", "color": [v * sfc.ambient_strength for v in background],
                    "occlusion": bool(sfc.ambient_occlusion)})
    for ob in depsgraph.objects:
        if ob.type != "LIGHT":
            continue
        li = ob.data
        label = f"Light '{ob.name}'"
        M = _np(ob.matrix_world)
        if not problems.check(np.all(np.isfinite(M)) and _finite([li.energy] + list(li.color)),
                              f"{label}: transform, colour or strength is NaN/inf"):
            continue
        if li.type == "SUN":
            z = M[:3, 2]
            n = np.linalg.norm(z)
            if not problems.check(n > 0, f"{label}: zero-scaled sun has no direction"):
                continue
            direction = [float(v) for v in -z / n]
            rt = _roundtrip(ob)
            if rt.get("direction_key") == direction and "direction_value" in rt:
                direction = rt["direction_value"]
            out.append({"type": "sun", "direction": direction,
                        "color": _vec(li.color), "irradiance": float(li.energy),
                        "angle": float(min(li.angle, math.pi - 1e-6))})
        elif li.type == "POINT":
            out.append({"type": "point", "position": [float(v) for v in M[:3, 3]],
                        "color": _vec(li.color), "power": float(li.energy),
                        "radius": float(li.shadow_soft_size)})
        # SPOT and AREA lights are not supported by the renderer: ignored (see docs/blender.md)
    return out


def atmosphere_dict(scene, problems):
    sfc = scene.fclouds
    fog = None
    layers = None
    if sfc.use_fog:
        fog = {"type": sfc.fog_type.lower(), "color": _vec(sfc.fog_color),
               "start": float(sfc.fog_start), "end": float(sfc.fog_end),
               "density": float(sfc.fog_density)}
        problems.check(_finite(fog["color"] + [fog["start"], fog["end"], fog["density"]]),
                       "Scene fog: a value is NaN/inf")
        problems.check(fog["end"] >= fog["start"],
                       f"Scene fog: End ({fog['end']:g}) must be ≥ Start ({fog['start']:g})")
    if sfc.use_layers:
        layers = [{"altitude": float(la.altitude), "color": _vec(la.color),
                   "attenuation": float(la.attenuation)} for la in sfc.layers]
        if problems.check(len(layers) >= 2, "Scene atmosphere layers: need at least 2 layers "
                                            f"(have {len(layers)})"):
            alts = [la["altitude"] for la in layers]
            problems.check(alts == sorted(alts),
                           "Scene atmosphere layers: altitudes must increase down the list")
    if fog is None and layers is None:
        return None
    return {"fog": fog, "layers": layers}


def render_dict(scene):
    sfc = scene.fclouds
    return {"samples_per_pixel": int(sfc.samples_per_pixel),
            "transmittance_epsilon": float(sfc.transmittance_epsilon),
            "tolerance": float(sfc.tolerance),
            "max_step": float(sfc.max_step) if sfc.use_max_step else None,
            "jitter": bool(sfc.jitter), "seed": int(sfc.seed),
            "adaptive_pixels": bool(sfc.adaptive_pixels),
            "leaf_tile": "auto" if sfc.leaf_tile == "AUTO" else int(sfc.leaf_tile),
            "multiple_scattering": ({"octaves": int(sfc.ms_octaves), "a": float(sfc.ms_a),
                                     "b": float(sfc.ms_b), "c": float(sfc.ms_c)}
                                    if sfc.use_multiple_scattering else None)}


# --------------------------------------------------------------------------------------------

def _translate(path, data, perturbations=None):
    """'objects[2].primitive.radii' -> "Cloud 'Name': primitive.radii";
    'objects[2].perturbations[1].radii' -> "Cloud 'Name': perturbation 'Empty': radii" when
    perturbations ({cloud name: [perturbation names]}) names it."""
    if path.startswith("objects["):
        try:
            i = int(path[len("objects["):path.index("]")])
            rest = path[path.index("]") + 1:].lstrip(".")
            name = data["objects"][i].get("name", i)
            kids = (perturbations or {}).get(name)
            if kids and rest.startswith("perturbations["):
                j = int(rest[len("perturbations["):rest.index("]")])
                if 0 <= j < len(kids):
                    sub = rest[rest.index("]") + 1:].lstrip(".")
                    return f"Cloud '{name}': perturbation '{kids[j]}'" + (f": {sub}" if sub else "")
            return f"Cloud '{name}': {rest}"
        except (ValueError, IndexError, KeyError):
            pass
    return path


def validate_with_renderer(data, base_dir=None, perturbations=None):
    """Problems the renderer's scene validator finds, translated to object names (and the
    perturbations' names, {cloud name: [names in order]}, where given)."""
    try:
        from ..render import scene as fc_scene
    except ImportError:
        return []
    return [f"{_translate(p, data, perturbations)}: {m}"
            for p, m in fc_scene.problems(data, base_dir=base_dir)]


def export_scene(depsgraph, base_dir=None, size=None, check=True, camera=None):
    """Scene description v1 of an evaluated depsgraph. Raises SyncError on bad values.

    ``size`` overrides the render size (width, height); ``base_dir`` makes texture file paths
    relative to it (for files written next to a JSON); ``camera`` replaces the scene camera
    by a ready scene-format camera dict (the 3D viewport's view)."""
    scene = depsgraph.scene_eval if hasattr(depsgraph, "scene_eval") else depsgraph.scene
    problems = _Problems()
    width, height = size if size else render_size(scene)
    if camera is None:
        cam = scene.camera.evaluated_get(depsgraph) if scene.camera else None
        camera = camera_dict(scene, cam, problems, width, height)
    data = {"format": FORMAT, "version": VERSION, "camera": camera}
    t = scene_time(scene)
    objects = []
    pnames = {}
    for ob in depsgraph.objects:
        if is_cloud(ob):
            names = pnames.setdefault(ob.name, [])
            objects.append(cloud_dict(ob, problems, base_dir, depsgraph, time=t, names=names))
    objects.sort(key=lambda o: o["name"])
    data["objects"] = objects
    bg = world_color(scene.world)
    data["background"] = bg
    data["film_transparent"] = bool(scene.render.film_transparent)
    data["lights"] = lights_list(depsgraph, scene, bg, problems)
    data["atmosphere"] = atmosphere_dict(scene, problems)
    data["render"] = render_dict(scene)
    if problems:
        raise SyncError(problems)
    if check:
        more = validate_with_renderer(data, base_dir, pnames)
        if more:
            raise SyncError(more)
    return data
