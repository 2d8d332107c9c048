"""Functional Clouds' bundled renderer (pure Python + numpy, no bpy).

Importable on its own as ``fclouds``; inside the Blender extension it is the subpackage
``.render``.  See docs/architecture.md.
"""

from .errors import RenderCancelled, SceneError
from .renderer import RenderResult, render_scene

__all__ = ["render_scene", "RenderResult", "SceneError", "RenderCancelled"]
__version__ = "0.1.0"
