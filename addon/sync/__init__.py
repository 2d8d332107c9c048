# SPDX-License-Identifier: GPL-3.0-or-later
"""Blender <-> scene description v1: ``export`` (depsgraph -> dict), ``importer`` (dict ->
objects) and the bpy-free maths in ``functions``."""
