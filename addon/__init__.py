# SPDX-License-Identifier: GPL-3.0-or-later
"""Functional Clouds: author volumetric clouds as perturbed quadric functions in Blender.

Extension package (Blender 4.2+). The bundled renderer is the bpy-free subpackage ``render``;
everything else here is the thin Blender layer: properties, operators, sync (depsgraph ->
scene description v1), panels, the viewport proxy mesh, the render engine and compositing.
"""

_modules_loaded = False


def _modules():
    # imported lazily so that importing the package never needs bpy state
    from . import properties, proxy, engine, compositing, preset_menus
    from . import operators, ui
    return (properties, operators, preset_menus, ui, engine, compositing, proxy)


def register():
    for m in _modules():
        m.register()


def unregister():
    for m in reversed(_modules()):
        try:
            m.unregister()
        except Exception as e:  # keep unregistering the rest
            print(f"functional_clouds: unregister of {m.__name__} failed: {e}")
