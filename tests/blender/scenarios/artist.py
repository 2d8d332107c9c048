"""Artist experience: generators + regenerate, presets, wind/keyframes/frame-range export,
animation render (issue 6)."""
import glob
import importlib
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))
from _common import emit, install, reset_scene  # noqa: E402

bpy, pkg = install(sys.argv[1])
mode = sys.argv[2] if len(sys.argv) > 2 else "all"
import numpy as np  # noqa: E402

gen = importlib.import_module(pkg + ".generators")
ex = importlib.import_module(pkg + ".sync.export")
fcr = importlib.import_module(pkg + ".render")
fcs = importlib.import_module(pkg + ".render.scene")
out = {}
tmp = tempfile.mkdtemp()


def kids(ob):
    return sorted((c for c in ob.children if c.fclouds.is_perturbation), key=lambda c: c.name)


def layout(ob):
    return [[round(v, 5) for v in k.location] + [round(v, 5) for v in k.scale]
            + [round(k.fclouds.perturbation_amplitude, 5)] for k in kids(ob)]


def export_cloud(ob):
    data = ex.export_scene(bpy.context.evaluated_depsgraph_get())
    return data, next(o for o in data["objects"] if o["name"] == ob.name)


if mode in ("all", "generators"):
    scene = reset_scene(bpy, (64, 36))
    gens = {}
    for kind in gen.KIND_IDS:
        for o in list(bpy.data.objects):
            if o.fclouds.is_cloud or o.fclouds.is_perturbation:
                bpy.data.objects.remove(o)
        scene.fclouds.use_layers = False
        r = bpy.ops.fclouds.add_cloud(kind=kind, seed=3, scale=2.0, location=(0, 0, 0))
        ob = bpy.context.active_object
        spec = gen.generate(kind, seed=3, size=2.0)
        data, od = export_cloud(ob)
        ordered = dict(spec, perturbations=sorted(spec["perturbations"],
                                                  key=lambda p: f"{ob.name}.{p['name']}"))
        ref = gen.object_scene(ordered, name=ob.name)
        # exported perturbations = the generator's (float32 transforms in Blender)
        pert_err = 0.0
        for pe, pr in zip(od["perturbations"], ref["perturbations"]):
            for key in ("center", "radii"):
                if key in pe and key in pr:
                    pert_err = max(pert_err, float(np.abs(np.subtract(pe[key], pr[key])).max()))
            if "quadric" in pe and "quadric" in pr:
                qa = np.array([pe["quadric"][k] for k in sorted(pe["quadric"])])
                qb = np.array([pr["quadric"][k] for k in sorted(pr["quadric"])])
                pert_err = max(pert_err, float(np.abs(qa - qb).max() / np.abs(qb).max()))
        prev = gen.preview_scene(spec, 64, 36)
        data["camera"] = prev["camera"]
        data["lights"] = [li for li in data["lights"] if li["type"] != "sun"] + \
            [li for li in prev["lights"] if li["type"] == "sun"]
        res = fcr.render_scene(fcs.validate(json.loads(json.dumps(data))))
        alpha = 1.0 - res.transmittance
        gens[kind] = {"result": list(r), "stored": ob.fclouds.generator_kind,
                      "seed": ob.fclouds.generator_seed,
                      "n_kids": len(kids(ob)), "n_spec": len(spec["perturbations"]),
                      "n_export": len(od["perturbations"]), "pert_err": pert_err,
                      "bounds": od.get("bounds"), "spec_bounds": spec["bounds"],
                      "density": od["material"]["density"],
                      "spec_density": (spec["material"] or {}).get("density"),
                      "finite": bool(np.isfinite(res.rgba).all()),
                      "alpha_max": float(alpha.max()), "shape": list(res.rgba.shape),
                      "layers": [la.altitude for la in scene.fclouds.layers]
                      if scene.fclouds.use_layers else None,
                      "atmosphere": data["atmosphere"] is not None}
    out["generators"] = gens

    # ---- regenerate in place: seed, size, undoable operator -----------------------------------
    for o in list(bpy.data.objects):
        if o.fclouds.is_cloud or o.fclouds.is_perturbation:
            bpy.data.objects.remove(o)
    bpy.ops.fclouds.add_cloud(kind="CUMULUS_MEDIOCRIS", seed=1, scale=2.0)
    ob = bpy.context.active_object
    name = ob.name
    l1 = layout(ob)
    ob.fclouds.generator_seed = 2
    rr = bpy.ops.fclouds.regenerate_cloud()
    ob = bpy.data.objects[name]
    l2 = layout(ob)
    ob.fclouds.generator_seed = 1
    bpy.ops.fclouds.regenerate_cloud()
    l3 = layout(bpy.data.objects[name])
    ob.fclouds.generator_size = 4.0
    bpy.ops.fclouds.regenerate_cloud()
    ob = bpy.data.objects[name]
    l4 = layout(ob)
    r5 = bpy.ops.fclouds.regenerate_cloud(use_stored=False, kind="SMOKE_PUFF", seed=5, scale=1.0)
    out["regen"] = {"result": list(rr), "differs": l1 != l2, "same_again": l1 == l3,
                    "same_count": len(l1) == len(l2),
                    "scaled": float(np.median(np.array(l4)[:, 3:6] / np.array(l1)[:, 3:6])),
                    "objects": len([o for o in bpy.data.objects if o.fclouds.is_perturbation]),
                    "kind_switch": [list(r5), ob.fclouds.generator_kind, ob.fclouds.generator_seed,
                                    len(kids(ob))],
                    "bl_options": sorted(bpy.types.FCLOUDS_OT_regenerate_cloud.bl_options)
                    if hasattr(bpy.types, "FCLOUDS_OT_regenerate_cloud") else None}
    try:
        opcls = bpy.ops.fclouds.regenerate_cloud.get_rna_type()
        out["regen"]["props"] = sorted(p.identifier for p in opcls.properties)
    except Exception as e:  # noqa: BLE001
        out["regen"]["props"] = str(e)

if mode in ("all", "presets"):
    scene = reset_scene(bpy, (32, 18))
    pm = importlib.import_module(pkg + ".preset_menus")
    bpy.ops.fclouds.add_cloud(kind="CUMULUS_HUMILIS", seed=1)
    ob = bpy.context.active_object
    look_dir = pm.user_preset_dir(pm.LOOK_SUBDIR, create=False)
    qual_dir = pm.user_preset_dir(pm.QUALITY_SUBDIR, create=False)
    files = sorted(os.path.basename(p) for p in glob.glob(os.path.join(look_dir, "*.py")))
    qfiles = sorted(os.path.basename(p) for p in glob.glob(os.path.join(qual_dir, "*.py")))
    found = sorted(n for d in bpy.utils.preset_paths(pm.LOOK_SUBDIR) for n in os.listdir(d))
    r = bpy.ops.script.execute_preset(filepath=os.path.join(look_dir, "Storm_Grey.py"),
                                      menu_idname="FCLOUDS_MT_look_presets")
    look = {"density": ob.fclouds.density, "albedo": list(ob.fclouds.albedo),
            "noise_octaves": ob.fclouds.noise_octaves}
    rq = bpy.ops.script.execute_preset(filepath=os.path.join(qual_dir, "Final.py"),
                                       menu_idname="FCLOUDS_MT_quality_presets")
    sfc = scene.fclouds
    qual = {"tolerance": sfc.tolerance, "samples": sfc.samples_per_pixel,
            "preset": sfc.quality_preset, "leaf_tile": sfc.leaf_tile}
    # what a .blend file stores for the leaf tile is the item's number: those saved before Auto
    # was added (0-5 for 1-32 px) read as the sizes they were
    stored = []
    for number in (4, 5, 0, 6):
        sfc["leaf_tile"] = number
        stored.append(sfc.leaf_tile)
    qual["leaf_tile_stored"] = stored
    sfc.leaf_tile = qual["leaf_tile"]
    # a user preset: save, change, re-apply
    ob.fclouds.density = 7.25
    ob.fclouds.texture_mode = "INVERSE"
    ra = bpy.ops.fclouds.look_preset_add(name="My Look")
    mine = os.path.join(look_dir, "My_Look.py")
    ob.fclouds.density = 1.0
    ob.fclouds.texture_mode = "PROPORTIONAL"
    bpy.ops.script.execute_preset(filepath=mine, menu_idname="FCLOUDS_MT_look_presets")
    sfc.tolerance = 0.0123
    rqa = bpy.ops.fclouds.quality_preset_add(name="My Quality")
    sfc.tolerance = 0.2
    bpy.ops.script.execute_preset(filepath=os.path.join(qual_dir, "My_Quality.py"),
                                  menu_idname="FCLOUDS_MT_quality_presets")
    out["presets"] = {"look_files": files, "quality_files": qfiles, "found": found,
                      "apply": list(r), "look": look, "apply_q": list(rq), "quality": qual,
                      "add": list(ra), "mine_exists": os.path.exists(mine),
                      "mine_density": ob.fclouds.density, "mine_mode": ob.fclouds.texture_mode,
                      "add_q": list(rqa), "mine_tol": sfc.tolerance,
                      "menus": [hasattr(bpy.types, m) for m in ("FCLOUDS_MT_look_presets",
                                                                  "FCLOUDS_MT_quality_presets")]}

if mode in ("all", "animation"):
    scene = reset_scene(bpy, (24, 16))
    scene.render.fps, scene.render.fps_base = 24, 1.0
    bpy.ops.fclouds.add_cloud(kind="SMOKE_PUFF", seed=2, scale=1.0, location=(0, 0, 0))
    ob = bpy.context.active_object
    ob.fclouds.wind = (2.4, 0.0, 0.0)
    ob.fclouds.wind_drift = 0.5
    ob.fclouds.noise_offset = (0.1, 0.2, 0.3)
    # growth: keyframed amplitude of one perturbation
    k0 = kids(ob)[0]
    k0.fclouds.perturbation_amplitude = -0.5
    k0.keyframe_insert(data_path="fclouds.perturbation_amplitude", frame=1)
    k0.fclouds.perturbation_amplitude = -2.0
    k0.keyframe_insert(data_path="fclouds.perturbation_amplitude", frame=3)
    frames = {}
    for f in (1, 2, 3):
        scene.frame_set(f)
        data, od = export_cloud(ob)
        frames[f] = od
    p_first = [p for p in frames[1]["perturbations"]]
    i0 = 0   # perturbations are exported in name order, as kids()
    out["wind"] = {
        "offsets": [frames[f]["material"]["texture"]["offset"] for f in (1, 2, 3)],
        "centers": [frames[f]["perturbations"][1]["center"] for f in (1, 2, 3)],
        "amps": [frames[f]["perturbations"][i0]["amplitude"] for f in (1, 2, 3)],
        "n": len(p_first)}
    # frame-range export operator
    scene.frame_start, scene.frame_end = 1, 3
    pattern = os.path.join(tmp, "anim", "scene_####.json")
    os.makedirs(os.path.dirname(pattern))
    scene.frame_set(2)
    r = bpy.ops.fclouds.export_scene(filepath=pattern, animation=True)
    written = sorted(os.path.basename(p) for p in glob.glob(os.path.join(tmp, "anim", "*.json")))
    amps = []
    for name in written:
        with open(os.path.join(tmp, "anim", name)) as fh:
            amps.append(json.load(fh)["objects"][0]["perturbations"][0]["amplitude"])
    out["export_range"] = {"result": list(r), "files": written, "amps": amps,
                           "frame_after": scene.frame_current}
    r1 = bpy.ops.fclouds.export_scene(filepath=os.path.join(tmp, "anim", "one.json"),
                                      animation=True, frame_start=2, frame_end=2)
    out["export_range"]["suffix"] = sorted(os.path.basename(p) for p in glob.glob(
        os.path.join(tmp, "anim", "one*.json")))
    # animation render: 2 frames through the engine
    scene.frame_start, scene.frame_end = 1, 2
    scene.render.image_settings.file_format = "PNG"
    if hasattr(scene.render.image_settings, "media_type"):
        scene.render.image_settings.media_type = "IMAGE"
    scene.render.filepath = os.path.join(tmp, "render", "frame_")
    scene.fclouds.quality_preset = "PREVIEW"
    rr = bpy.ops.render.render(animation=True)
    pngs = sorted(os.path.basename(p) for p in glob.glob(os.path.join(tmp, "render", "*.png")))
    out["render_anim"] = {"result": list(rr), "files": pngs}
    if len(pngs) == 2:
        from_png = []
        for p in pngs:
            img = bpy.data.images.load(os.path.join(tmp, "render", p))
            px = np.empty(len(img.pixels), np.float32)
            img.pixels.foreach_get(px)
            from_png.append(px)
        out["render_anim"]["differ"] = float(np.abs(from_png[0] - from_png[1]).max())

emit(out)
