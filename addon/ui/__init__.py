# SPDX-License-Identifier: GPL-3.0-or-later
"""Panels and lists."""
from . import panels


def register():
    panels.register()


def unregister():
    panels.unregister()
