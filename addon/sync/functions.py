# SPDX-License-Identifier: GPL-3.0-or-later
"""bpy-free maths of the sync: perturbation transforms <-> scene-format perturbations,
and Blender camera parameters -> scene-format camera values.

A perturbation child maps the unit sphere through its affine transform X = A u + t (relative to
its cloud, object space of the cloud).  Its function is

    Q(X) = 1 - |A^-1 (X - t)|^2 = 1 - (X - t)^T G (X - t),   G = A^-T A^-1

which is written as center+radii when A is diagonal (no rotation or shear) and otherwise as the
ten general coefficients ``[xx, yy, zz, xy, xz, yz, x, y, z, c]`` (Q = xx x^2 + ... + xy x y + ...).
"""
import math

import numpy as np

COEFF_NAMES = ("xx", "yy", "zz", "xy", "xz", "yz", "x", "y", "z", "c")


def _f(x):
    return float(x)


def perturbation_from_affine(A, t, amplitude, diag_tol=1e-6):
    """Scene-format perturbation of the ellipsoid X = A u + t, |u| <= 1."""
    A = np.asarray(A, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    off = A - np.diag(np.diag(A))
    scale = max(np.abs(A).max(), 1e-300)
    if np.abs(off).max() <= diag_tol * scale:
        return {"center": [_f(v) for v in t], "radii": [_f(abs(v)) for v in np.diag(A)],
                "amplitude": _f(amplitude)}
    B = np.linalg.inv(A)
    G = B.T @ B
    G = 0.5 * (G + G.T)
    lin = 2.0 * G @ t
    c = 1.0 - t @ G @ t
    coef = [-G[0, 0], -G[1, 1], -G[2, 2], -2 * G[0, 1], -2 * G[0, 2], -2 * G[1, 2],
            lin[0], lin[1], lin[2], c]
    return {"quadric": {k: _f(v) for k, v in zip(COEFF_NAMES, coef)}, "amplitude": _f(amplitude)}


def ellipsoid_from_perturbation(p):
    """Inverse of :func:`perturbation_from_affine`: (A rotation*scale 3x3, t, amplitude) of a
    scene-format perturbation, or raises ValueError when its quadric is not an ellipsoid.

    A general quadric k (1 - (X-t)^T G' (X-t)) with k > 0 is accepted; the amplitude absorbs k^3.
    """
    amp = float(p["amplitude"])
    if "quadric" not in p:
        return np.diag([float(r) for r in p["radii"]]), np.array(p["center"], float), amp
    q = p["quadric"]
    xx, yy, zz, xy, xz, yz, x, y, z, c = (float(q.get(k, 0.0)) for k in COEFF_NAMES)
    G = -np.array([[xx, xy / 2, xz / 2], [xy / 2, yy, yz / 2], [xz / 2, yz / 2, zz]])
    b = np.array([x, y, z])
    lam = np.linalg.eigvalsh(G)
    if lam.min() <= 0:
        raise ValueError("perturbation quadric is not an ellipsoid (its quadratic part is not "
                         "negative definite)")
    t = np.linalg.solve(G, b / 2.0)
    k = c + t @ G @ t
    if k <= 0:
        raise ValueError("perturbation quadric has an empty support (Q ≤ 0 everywhere)")
    Gp = G / k
    lam, V = np.linalg.eigh(Gp)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    A = V @ np.diag(1.0 / np.sqrt(lam))
    return A, t, amp * k ** 3


def sensor_fit(fit, width, height):
    """Resolve Blender's sensor fit AUTO to HORIZONTAL/VERTICAL (pixel aspect 1)."""
    if fit == "AUTO":
        return "HORIZONTAL" if width >= height else "VERTICAL"
    return fit


def camera_values(cam_type, lens, sensor_width, sensor_height, fit, ortho_scale,
                  shift_x, shift_y, width, height):
    """(fov_y_deg or None, ortho_height or None, [shift_x, shift_y]) for scene format v1.

    Blender's fitted axis gets the sensor size (AUTO: sensor_width on the larger dimension);
    its shift is in units of the fitted dimension, the format's in units of the larger one.
    """
    resolved = sensor_fit(fit, width, height)
    sensor = sensor_width if (fit == "AUTO" or resolved == "HORIZONTAL") else sensor_height
    fitted_px = width if resolved == "HORIZONTAL" else height
    larger_px = max(width, height)
    k = fitted_px / larger_px
    shift = [float(shift_x) * k, float(shift_y) * k]
    if cam_type == "ORTHO":
        # ortho_scale spans the fitted axis
        h = ortho_scale * (height / width) if resolved == "HORIZONTAL" else ortho_scale
        return None, float(h), shift
    half_fit = (sensor / 2.0) / lens            # tan(half angle) along the fitted axis
    half_y = half_fit * (height / width) if resolved == "HORIZONTAL" else half_fit
    return float(math.degrees(2.0 * math.atan(half_y))), None, shift


def crop_camera(cam, x0, y0, w, h):
    """Camera dict rendering only the pixel window [x0, x0+w) x [y0, y0+h) (y0 from the TOP)
    of ``cam`` at the same pixel size: a narrower frustum with a shifted centre."""
    W, H = cam["width"], cam["height"]
    out = dict(cam)
    out["width"], out["height"] = int(w), int(h)
    L, Ln = max(W, H), max(w, h)
    sx, sy = cam.get("shift", [0.0, 0.0])
    # optical axis (screen position 0) in pixels of the full image, x from the left and y from
    # the bottom (see fclouds.camera: sx = (2x/W - 1 + 2 shift_x L/W) half_x)
    ax = W / 2.0 - sx * L
    ay = H / 2.0 - sy * L
    # centre of the window, same axes
    cx_win = x0 + w / 2.0
    cy_win = H - (y0 + h / 2.0)
    out["shift"] = [float((cx_win - ax) / Ln), float((cy_win - ay) / Ln)]
    if cam["type"] == "perspective":
        half_y = math.tan(math.radians(cam["fov_y_deg"]) / 2.0)
        out["fov_y_deg"] = float(math.degrees(2.0 * math.atan(half_y * h / H)))
    else:
        out["ortho_height"] = float(cam["ortho_height"] * h / H)
    return out
