"""Independent reference: brute-force fine-step integration of a scene, written from the scene
description's formulas alone (it shares no code with the renderer but the texture lookup)."""

import math

import numpy as np


def look_at(pos, at, up=(0, 0, 1)):
    pos, at, up = (np.asarray(v, dtype=float) for v in (pos, at, up))
    f = at - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = r, u, -f, pos
    return M.tolist()


def untextured_cumulus(**material):
    """examples/cumulus.json (a scene dict, not validated) with its cloud cut down to issue 5's
    untextured cumulus: the base and its first 12 bulges, no texture, material updated."""
    import json
    import os
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(root, "examples", "cumulus.json")) as f:
        data = json.load(f)
    obj = data["objects"][0]
    obj["perturbations"] = [p for p in obj["perturbations"] if p["amplitude"] < 0][:12]
    obj["material"].update(texture=None, **material)
    return data


def trs(t=(0, 0, 0), rot_axis=(0, 0, 1), angle=0.0, scale=(1, 1, 1)):
    """4x4 object matrix: translation t, rotation by angle about rot_axis, then scale."""
    a = np.asarray(rot_axis, float)
    a /= np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    M = np.eye(4)
    M[:3, :3] = R @ np.diag(scale)
    M[:3, 3] = t
    return M


def pixel_rays(cam, W=None, H=None):
    """World rays (origin, unit direction, depth per unit length) through pixel centres,
    row 0 = top, straight from the camera convention in docs/scene-format.md."""
    W = W or cam["width"]
    H = H or cam["height"]
    M = np.asarray(cam["matrix_world"], float)
    R = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
    eye = M[:3, 3]
    jj, ii = np.mgrid[0:H, 0:W]
    u = ((ii + 0.5) / W * 2 - 1).ravel()
    v = (1 - (jj + 0.5) / H * 2).ravel()
    if cam["type"] == "perspective":
        ty = math.tan(math.radians(cam["fov_y_deg"]) / 2)
        tx = ty * W / H
        dc = np.stack([u * tx, v * ty, -np.ones_like(u)], 1)
        depth_per_len = 1 / np.linalg.norm(dc, axis=1)
        d = dc @ R.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(eye, d.shape).copy()
    else:
        hy = cam["ortho_height"] / 2
        hx = hy * W / H
        oc = np.stack([u * hx, v * hy, np.zeros_like(u)], 1)
        o = oc @ R.T + eye
        d = np.broadcast_to(-R[:, 2], o.shape).copy()
        depth_per_len = np.ones(len(u))
    return o, d, depth_per_len


def F_object(obj, p):
    """F of a scene object at object-space points (n, 3), from the format's formulas."""
    prim = obj["primitive"]
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    k = prim["type"]
    if k == "ellipsoid":
        a, b, c = prim["radii"]
        F = (x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2 - 1
    elif k == "cylinder":
        a, b = prim["radii"]
        F = (x / a) ** 2 + (y / b) ** 2 - 1
    elif k == "cone":
        a, b = prim["radii"]
        F = (x / a) ** 2 + (y / b) ** 2 - z ** 2
    elif k == "paraboloid":
        a, b = prim["radii"]
        F = (x / a) ** 2 + (y / b) ** 2 - z
    elif k == "plane":
        F = p @ np.asarray(prim["normal"], float) - prim["offset"]
    elif k == "general":
        F = general(prim["coefficients"], p)
    else:
        raise NotImplementedError(k)
    for pt in obj.get("perturbations", []):
        if "quadric" in pt:
            q = general(pt["quadric"], p)
        else:
            q = 1 - (((p - np.asarray(pt["center"])) / np.asarray(pt["radii"])) ** 2).sum(1)
        F = F + pt["amplitude"] * np.maximum(q, 0) ** 3
    return F


def general(c, p):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    g = lambda k: c.get(k, 0.0)
    return (g("xx") * x * x + g("yy") * y * y + g("zz") * z * z + g("xy") * x * y
            + g("xz") * x * z + g("yz") * y * z + g("x") * x + g("y") * y + g("z") * z + g("c"))


def sigma_world(scene, pw, textures=None):
    total = np.zeros(len(pw))
    for i, obj in enumerate(scene["objects"]):
        M = np.asarray(obj.get("matrix_world", np.eye(4)), float)
        Minv = np.linalg.inv(M)
        p = pw @ Minv[:3, :3].T + Minv[:3, 3]
        F = F_object(obj, p)
        mat = obj["material"]
        w = mat.get("edge", 0.0)
        s = np.clip(-F / w, 0, 1) if w > 0 else (F <= 0).astype(float)
        if obj.get("bounds"):
            lo, hi = np.asarray(obj["bounds"]["min"]), np.asarray(obj["bounds"]["max"])
            s = s * np.all((p >= lo) & (p <= hi), axis=1)
        if textures and i in textures:
            t = textures[i](p)
            s = s * (1 - t if mat.get("texture_mode") == "inverse" else t)
        total += mat["density"] * s
    return total


def march(scene, s0, s1, n, textures=None, ambient=1.0, W=None, H=None):
    """Brute force: midpoint rule with n steps over distance [s0, s1] along every pixel ray.

    Returns (alpha, radiance) per pixel for albedo-1 volumes under uniform ambient light."""
    o, d, _ = pixel_rays(scene["camera"], W, H)
    ds = (s1 - s0) / n
    tau = np.zeros(len(o))
    rad = np.zeros(len(o))
    for k in range(n):
        s = s0 + (k + 0.5) * ds
        sig = sigma_world(scene, o + s * d, textures)
        dt = sig * ds
        rad += np.exp(-tau) * (-np.expm1(-dt)) * ambient
        tau += dt
    return 1 - np.exp(-tau), rad
