"""Install the built zip, check enabled + operators, disable, re-enable."""
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from _common import emit, install  # noqa: E402

OPS = ["add_cloud", "add_primitive", "add_perturbation", "remove_perturbation",
       "select_perturbation", "export_scene", "import_scene", "setup_compositing", "update_proxy"]

bpy, pkg = install(sys.argv[1])


def state():
    return {"enabled": pkg in bpy.context.preferences.addons.keys(),
            "ops": [op for op in OPS if hasattr(bpy.ops.fclouds, op)
                    and _op_exists(op)],
            "engine": _engine_ok(),
            "object_props": hasattr(bpy.types.Object, "fclouds"),
            "scene_props": hasattr(bpy.types.Scene, "fclouds")}


def _engine_ok():
    r = bpy.context.scene.render
    old = r.engine
    try:
        r.engine = "FUNCTIONAL_CLOUDS"
    except TypeError:
        return False
    r.engine = old
    return True


def _op_exists(op):
    try:
        getattr(bpy.ops.fclouds, op).get_rna_type()
        return True
    except (KeyError, AttributeError, RuntimeError):
        return False


first = state()
import bl_ui  # noqa: E402,F401
compat = "FUNCTIONAL_CLOUDS" in bpy.types.RENDER_PT_format.COMPAT_ENGINES \
    if hasattr(bpy.types.RENDER_PT_format, "COMPAT_ENGINES") else None
bpy.ops.preferences.addon_disable(module=pkg)
disabled = state()
compat_after = "FUNCTIONAL_CLOUDS" in getattr(bpy.types.RENDER_PT_format, "COMPAT_ENGINES",
                                              set())
bpy.ops.preferences.addon_enable(module=pkg)
again = state()
bpy.ops.preferences.addon_disable(module=pkg)
bpy.ops.preferences.addon_enable(module=pkg)
third = state()
mod = sys.modules[pkg]
emit({"first": first, "disabled": disabled, "again": again, "third": third,
      "compat": compat, "compat_after_disable": compat_after, "package": pkg,
      "file": mod.__file__, "has_bl_info": hasattr(mod, "bl_info"),
      "version": list(bpy.app.version)})
