# SPDX-License-Identifier: GPL-3.0-or-later
"""Operators (bl_idname ``fclouds.*``)."""
from . import cloud, io, misc

_modules = (cloud, io, misc)


def register():
    for m in _modules:
        m.register()


def unregister():
    for m in reversed(_modules):
        m.unregister()
