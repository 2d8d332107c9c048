# SPDX-License-Identifier: GPL-3.0-or-later
"""Viewport proxy: a mesh of the surface F = 0 of a cloud, by marching tetrahedra in numpy.

The cloud object's own mesh data is the proxy (so it can be selected and transformed like any
object). It is made invisible to other engines' rays (camera, shadow, diffuse, glossy,
transmission, volume) so Cycles/EEVEE renders of a shared scene do not show it.

A ``depsgraph_update_post`` handler rebuilds the proxy only when the cloud's definition (its
function: primitive, bounds, perturbation children) changed, hashing the definition; the grid
resolution used by the handler adapts down when a rebuild took too long, so dragging a
perturbation never stalls the UI.
"""
import hashlib
import json
import time

import bpy
import numpy as np
from bpy.app.handlers import persistent

from .sync import export as ex
from .sync import functions as fn

HANDLER_BUDGET_S = 0.05      # a handler rebuild slower than this lowers the resolution
MIN_HANDLER_RES = 12

_state = {}                  # session_uid -> {"hash": str, "res": int}
_busy = False

# ------------------------------------------------------------------------------------------
# the function F from a scene-format object (object space)


def _primitive_coef(prim):
    t = prim["type"]
    c = np.zeros(10)
    if t == "ellipsoid":
        a, b, cc = prim["radii"]
        c[:3] = [1 / a ** 2, 1 / b ** 2, 1 / cc ** 2]
        c[9] = -1.0
    elif t in ("cylinder", "cone", "paraboloid"):
        a, b = prim["radii"][:2]
        c[0], c[1] = 1 / a ** 2, 1 / b ** 2
        if t == "cylinder":
            c[9] = -1.0
        elif t == "cone":
            c[2] = -1.0
        else:
            c[8] = -1.0
    elif t == "hyperboloid":
        a, b, cc = prim["radii"]
        c[:3] = [1 / a ** 2, 1 / b ** 2, -1 / cc ** 2]
        c[9] = -1.0 if int(prim.get("sheets", 1)) == 1 else 1.0
    elif t == "plane":
        c[6:9] = prim["normal"]
        c[9] = -float(prim["offset"])
    else:
        c[:] = [prim["coefficients"].get(k, 0.0) for k in fn.COEFF_NAMES]
    return c


def _pert_coef(p):
    if "quadric" in p:
        return np.array([p["quadric"].get(k, 0.0) for k in fn.COEFF_NAMES], float)
    cx, cy, cz = p["center"]
    inv = 1.0 / np.asarray(p["radii"], float) ** 2
    cen = np.array([cx, cy, cz])
    return np.array([-inv[0], -inv[1], -inv[2], 0, 0, 0, *(2 * cen * inv),
                     1.0 - np.sum(cen ** 2 * inv)])


def _phi(p):
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    return np.stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones_like(x)], -1)


def evaluate_F(spec, points):
    """F(X) = Q0(X) + Σ f_i max(Q_i(X), 0)³ at object-space points (..., 3)."""
    ph = _phi(np.asarray(points, float))
    v = ph @ _primitive_coef(spec["primitive"])
    perts = spec.get("perturbations") or []
    if perts:
        P = np.array([_pert_coef(p) for p in perts])
        amp = np.array([float(p["amplitude"]) for p in perts])
        q = np.maximum(ph @ P.T, 0.0)
        v = v + (q * q * q) @ amp
    return v


def object_box(spec):
    """Object-space box containing {F <= 0} (within bounds if any)."""
    prim = spec["primitive"]
    lo = hi = None
    if prim["type"] == "ellipsoid":
        r = np.asarray(prim["radii"], float)
        lo, hi = -r, r.copy()
        for p in spec.get("perturbations") or []:
            if float(p["amplitude"]) >= 0:
                continue
            try:
                A, t, _ = fn.ellipsoid_from_perturbation(p)
            except (ValueError, np.linalg.LinAlgError):
                continue
            half = np.sqrt(np.sum(A * A, axis=1))
            lo, hi = np.minimum(lo, t - half), np.maximum(hi, t + half)
    b = spec.get("bounds")
    if b:
        blo, bhi = np.asarray(b["min"], float), np.asarray(b["max"], float)
        if lo is None:
            lo, hi = blo, bhi
        else:
            lo, hi = np.maximum(lo, blo), np.minimum(hi, bhi)
    if lo is None:
        r = np.asarray((prim.get("radii") or [1, 1, 1]) + [1] * 3, float)[:3]
        lo, hi = -2 * r, 2 * r
    return lo, hi


# ------------------------------------------------------------------------------------------
# marching tetrahedra

# cube corners (i, j, k offsets) and the 6 tetrahedra of the Kuhn triangulation around the
# main diagonal 0-6 (consistent between neighbouring cubes)
_CORNERS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                     [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]])
_TETS = np.array([[0, 5, 1, 6], [0, 1, 2, 6], [0, 2, 3, 6],
                  [0, 3, 7, 6], [0, 7, 4, 6], [0, 4, 5, 6]])


def _case_table():
    """case (4-bit inside mask) -> list of triangles, each 3 tet edges (a, b) and an
    (inside, outside) vertex pair giving the outward direction."""
    table = {}
    for case in range(16):
        ins = [v for v in range(4) if case >> v & 1]
        out = [v for v in range(4) if not case >> v & 1]
        tris = []
        if len(ins) == 1:
            a = ins[0]
            tris.append(([(a, o) for o in out], (a, out[0])))
        elif len(ins) == 3:
            a = out[0]
            tris.append(([(i, a) for i in ins], (ins[0], a)))
        elif len(ins) == 2:
            a, b = ins
            c, d = out
            tris.append(([(a, c), (b, c), (b, d)], (a, c)))
            tris.append(([(a, c), (b, d), (a, d)], (a, c)))
        table[case] = tris
    return table


_TABLE = _case_table()


def marching_tetrahedra(values, origin, step):
    """Triangle mesh of the level set values = 0 of a grid (nx, ny, nz) of samples (inside
    where values <= 0). Returns (verts (n, 3) float, tris (m, 3) int), outward-facing."""
    values = np.asarray(values, float)
    nx, ny, nz = values.shape
    if min(nx, ny, nz) < 2:
        return np.zeros((0, 3)), np.zeros((0, 3), int)
    flat = values.ravel()
    ii, jj, kk = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1),
                             indexing="ij")
    base = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], 1)        # (C, 3)
    strides = np.array([ny * nz, nz, 1])
    corner_idx = (base[:, None, :] + _CORNERS[None]) @ strides      # (C, 8)
    inside = flat <= 0
    ins_c = inside[corner_idx]
    mixed = np.any(ins_c, 1) & ~np.all(ins_c, 1)
    corner_idx = corner_idx[mixed]
    tet_idx = corner_idx[:, _TETS].reshape(-1, 4)                   # (T, 4) grid indices
    tin = inside[tet_idx]
    case = (tin * (1 << np.arange(4))).sum(1)
    tri_edges, tri_dirs = [], []
    for c, tris in _TABLE.items():
        if not tris:
            continue
        sel = tet_idx[case == c]
        if not len(sel):
            continue
        for edges, (vi, vo) in tris:
            ek = []
            for (a, b) in edges:
                ga, gb = sel[:, a], sel[:, b]
                ek.append(np.stack([np.minimum(ga, gb), np.maximum(ga, gb)], 1))
            tri_edges.append(np.stack(ek, 1))                     # (n, 3, 2)
            tri_dirs.append(np.stack([sel[:, vi], sel[:, vo]], 1))  # (n, 2)
    if not tri_edges:
        return np.zeros((0, 3)), np.zeros((0, 3), int)
    E = np.concatenate(tri_edges)            # (m, 3, 2)
    D = np.concatenate(tri_dirs)             # (m, 2)
    keys = E[..., 0].astype(np.int64) * flat.size + E[..., 1]
    uniq, inv = np.unique(keys.ravel(), return_inverse=True)
    ga, gb = uniq // flat.size, uniq % flat.size
    va, vb = flat[ga], flat[gb]
    denom = va - vb
    tpar = np.where(np.abs(denom) > 1e-300, va / np.where(denom == 0, 1, denom), 0.5)
    tpar = np.clip(tpar, 0.0, 1.0)

    def pos(g):
        k = g % nz
        j = (g // nz) % ny
        i = g // (ny * nz)
        return np.stack([i, j, k], 1).astype(float)
    pa, pb = pos(ga), pos(gb)
    verts = origin + (pa + (pb - pa) * tpar[:, None]) * step
    tris = inv.reshape(-1, 3)
    # orient outward: normal along (outside vertex - inside vertex)
    p0, p1, p2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    nrm = np.cross(p1 - p0, p2 - p0)
    out_dir = (pos(D[:, 1]) - pos(D[:, 0])) * step
    flip = np.einsum("ij,ij->i", nrm, out_dir) < 0
    tris[flip] = tris[flip][:, ::-1]
    # drop degenerate triangles (two corners on the same welded vertex)
    ok = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return verts, tris[ok]


def polygonise(spec, resolution=32):
    """(verts, tris) of F = 0 over the object's box at ``resolution`` cells per longest side."""
    lo, hi = object_box(spec)
    size = np.maximum(hi - lo, 1e-9)
    pad = size * 0.02 + 1e-6
    lo, hi = lo - pad, hi + pad
    size = hi - lo
    step_len = size.max() / resolution
    n = np.maximum(2, np.ceil(size / step_len).astype(int) + 1)
    step = size / (n - 1)
    axes = [lo[i] + step[i] * np.arange(n[i]) for i in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    P = np.stack([X, Y, Z], -1)
    vals = evaluate_F(spec, P.reshape(-1, 3)).reshape(P.shape[:3])
    b = spec.get("bounds")
    if b:   # outside the clip box counts as outside
        m = np.all((P >= np.asarray(b["min"])) & (P <= np.asarray(b["max"])), -1)
        vals = np.where(m, vals, np.maximum(vals, 1e-6) + 1e-3 * (~m))
    # the border of the grid is outside (closes surfaces cut by the box)
    vals[[0, -1], :, :] = np.maximum(vals[[0, -1], :, :], 1e-6)
    vals[:, [0, -1], :] = np.maximum(vals[:, [0, -1], :], 1e-6)
    vals[:, :, [0, -1]] = np.maximum(vals[:, :, [0, -1]], 1e-6)
    return marching_tetrahedra(vals, lo, step)


# ------------------------------------------------------------------------------------------
# Blender side

def setup_proxy_object(ob):
    """Make a cloud's mesh object a viewport-only proxy (invisible to Cycles/EEVEE rays)."""
    for attr in ("visible_camera", "visible_diffuse", "visible_glossy", "visible_transmission",
                 "visible_volume_scatter", "visible_shadow"):
        if hasattr(ob, attr):
            setattr(ob, attr, False)
    ob.display_type = "SOLID"
    ob.color = (0.85, 0.88, 0.95, 1.0)


def definition(ob):
    """Scene-format object of an original cloud from its properties (no depsgraph), or None
    with the problems when it has bad values."""
    problems = ex._Problems()
    spec = ex.cloud_dict(ob, problems, matrix_world=np.eye(4))
    if problems:
        return None, list(problems)
    return spec, []


def _hash(spec):
    d = dict(spec)
    d.pop("name", None)
    d.pop("matrix_world", None)
    d.pop("material", None)
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()


def update_proxy(ob, force=False, resolution=None):
    """Rebuild the proxy mesh of cloud ``ob`` if its definition changed. Returns True when the
    mesh was rebuilt, False when unchanged; raises ValueError with the problems."""
    if ob.type != "MESH":
        return False
    spec, problems = definition(ob)
    if spec is None:
        raise ValueError("; ".join(problems))
    res = int(resolution or ob.fclouds.proxy_resolution)
    h = _hash(spec)
    st = _state.setdefault(ob.session_uid, {})
    if not force and st.get("hash") == h:
        return False
    verts, tris = polygonise(spec, res)
    me = ob.data
    me.clear_geometry()
    if len(tris):
        me.vertices.add(len(verts))
        me.vertices.foreach_set("co", verts.astype(np.float32).ravel())
        me.loops.add(3 * len(tris))
        me.loops.foreach_set("vertex_index", tris.astype(np.int32).ravel())
        me.polygons.add(len(tris))
        me.polygons.foreach_set("loop_start", np.arange(0, 3 * len(tris), 3, dtype=np.int32))
        me.update(calc_edges=True)
        me.validate(verbose=False)
    me.update()
    st["hash"] = h
    return True


_cloud_of = ex.cloud_of


@persistent
def _on_depsgraph_update(scene, depsgraph):
    global _busy
    if _busy:
        return
    clouds = {}
    for u in depsgraph.updates:
        idv = u.id
        if not isinstance(idv, bpy.types.Object):
            continue
        ob = _cloud_of(idv.original)
        if ob is not None and ob.fclouds.proxy_auto:
            clouds[ob.name] = ob
    if not clouds:
        return
    _busy = True
    try:
        for ob in clouds.values():
            st = _state.setdefault(ob.session_uid, {})
            res = min(int(ob.fclouds.proxy_resolution), st.get("res", 40))
            t0 = time.perf_counter()
            try:
                built = update_proxy(ob, resolution=res)
            except (ValueError, ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError):
                continue        # bad values: the panel and the engine report them
            if built:
                dt = time.perf_counter() - t0
                if dt > HANDLER_BUDGET_S and res > MIN_HANDLER_RES:
                    st["res"] = max(MIN_HANDLER_RES, int(res * 0.75))
                elif dt < HANDLER_BUDGET_S / 4:
                    st["res"] = min(64, res + 4)
    finally:
        _busy = False


def register():
    if _on_depsgraph_update not in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.append(_on_depsgraph_update)


def unregister():
    if _on_depsgraph_update in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(_on_depsgraph_update)
    _state.clear()
