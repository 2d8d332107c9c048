# SPDX-License-Identifier: GPL-3.0-or-later
"""Clouds composited over the Blender scene rendered by Cycles/EEVEE.

Design (see docs/blender.md): the scene using FUNCTIONAL_CLOUDS gets a *base scene* that links
the same collections, objects, camera and world and renders with Cycles/EEVEE. The main scene's
compositor is ``RLayers(base) → Alpha Over ← RLayers(main)`` so F12 and ``blender -b f -f 1``
produce the composite. Depth correctness is not done by Z-combine (wrong for semi-transparent
clouds): the engine gives the renderer the camera depth of the opaque geometry per pixel as the
end of each ray, so clouds behind geometry vanish and clouds in front veil it by their own
transmittance, and Alpha Over (premultiplied) then is exact.
"""
import bpy
from bpy.app.handlers import persistent

NODE_TAG = "fclouds"


def _engine_id(name):
    items = {i.identifier for i in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    if name.startswith("BLENDER_EEVEE"):
        for cand in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE"):
            if cand in items:
                return cand
    return name


def sync_base(scene):
    """Copy camera, world, frame and output size of ``scene`` to its base scene."""
    base = scene.fclouds.base_scene
    if base is None or base == scene:
        return
    base.camera = scene.camera
    base.world = scene.world
    r, b = scene.render, base.render
    b.resolution_x, b.resolution_y = r.resolution_x, r.resolution_y
    b.resolution_percentage = r.resolution_percentage
    b.pixel_aspect_x, b.pixel_aspect_y = r.pixel_aspect_x, r.pixel_aspect_y
    b.use_border, b.use_crop_to_border = r.use_border, r.use_crop_to_border
    b.border_min_x, b.border_max_x = r.border_min_x, r.border_max_x
    b.border_min_y, b.border_max_y = r.border_min_y, r.border_max_y
    if base.frame_current != scene.frame_current:
        base.frame_set(scene.frame_current)
    base.frame_start, base.frame_end = scene.frame_start, scene.frame_end
    for vl in base.view_layers:
        vl.use_pass_z = True
    # objects added to the main scene's master collection since the setup
    for ob in scene.collection.objects:
        if ob.name not in base.collection.objects:
            base.collection.objects.link(ob)
    for coll in scene.collection.children:
        if coll.name not in base.collection.children:
            base.collection.children.link(coll)


def _tree(scene):
    """The compositor node tree of a scene (Blender 5: a node group datablock)."""
    if "compositing_node_group" in bpy.types.Scene.bl_rna.properties:
        ng = scene.compositing_node_group
        if ng is None:
            ng = bpy.data.node_groups.new(f"{scene.name} Compositing", "CompositorNodeTree")
            scene.compositing_node_group = ng
        return ng, True
    scene.use_nodes = True
    return scene.node_tree, False


def build_nodes(scene, base):
    tree, is_group = _tree(scene)
    for n in list(tree.nodes):
        tree.nodes.remove(n)
    rl_base = tree.nodes.new("CompositorNodeRLayers")
    rl_base.name = rl_base.label = "Base (Blender scene)"
    rl_base.scene = base
    rl_base.location = (-400, 200)
    rl_main = tree.nodes.new("CompositorNodeRLayers")
    rl_main.name = rl_main.label = "Clouds"
    rl_main.scene = scene
    rl_main.location = (-400, -150)
    over = tree.nodes.new("CompositorNodeAlphaOver")
    over.name = over.label = "Clouds over Base"
    over.location = (0, 0)
    if "Background" in over.inputs:            # Blender 5
        bg_in, fg_in = over.inputs["Background"], over.inputs["Foreground"]
    else:                                      # Blender 4.x: Fac, Image, Image
        bg_in, fg_in = over.inputs[1], over.inputs[2]
    tree.links.new(rl_base.outputs["Image"], bg_in)
    tree.links.new(rl_main.outputs["Image"], fg_in)
    if is_group:
        if not any(getattr(i, "in_out", "") == "OUTPUT" for i in tree.interface.items_tree):
            tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        out = tree.nodes.new("NodeGroupOutput")
        out.location = (300, 0)
        tree.links.new(over.outputs["Image"], out.inputs[0])
    else:
        out = tree.nodes.new("CompositorNodeComposite")
        out.location = (300, 0)
        tree.links.new(over.outputs["Image"], out.inputs["Image"])
    viewer = tree.nodes.new("CompositorNodeViewer")
    viewer.location = (300, -200)
    tree.links.new(over.outputs["Image"], viewer.inputs[0])
    return tree


def setup(scene, base_engine="CYCLES"):
    """Create/refresh the base scene and the compositor of ``scene``. Returns the base scene."""
    if scene.render.engine != "FUNCTIONAL_CLOUDS":
        scene.render.engine = "FUNCTIONAL_CLOUDS"
    base = scene.fclouds.base_scene
    if base is None or base == scene:
        base = bpy.data.scenes.new(f"{scene.name}.Base")
        base.render.film_transparent = scene.render.film_transparent
        scene.fclouds.base_scene = base
    base.render.engine = _engine_id(base_engine)
    if base.render.engine == "CYCLES" and hasattr(base, "cycles"):
        base.cycles.device = "CPU"
    for ob in scene.collection.objects:
        if ob.name not in base.collection.objects:
            base.collection.objects.link(ob)
    for coll in scene.collection.children:
        if coll.name not in base.collection.children:
            base.collection.children.link(coll)
    sync_base(scene)
    for vl in scene.view_layers:
        vl.use_pass_z = True
    scene.render.use_compositing = True
    build_nodes(scene, base)
    return base


@persistent
def _render_pre(scene, *args):
    try:
        if getattr(scene, "fclouds", None) is not None and scene.fclouds.base_scene is not None:
            sync_base(scene)
    except (AttributeError, RuntimeError, ReferenceError) as e:
        print(f"Functional Clouds: could not sync the base scene: {e}")


def register():
    if _render_pre not in bpy.app.handlers.render_pre:
        bpy.app.handlers.render_pre.append(_render_pre)


def unregister():
    if _render_pre in bpy.app.handlers.render_pre:
        bpy.app.handlers.render_pre.remove(_render_pre)
