"""Scene description v1: load, validate, normalize and dump.

The format is documented in ``docs/scene-format.md`` and described by
``schema/scene.schema.json``.  Validation is strict and collects every problem;
each problem names its JSON path (``objects[2].perturbations[0].radii``).
Loading never evaluates anything: values are only type- and range-checked.

Public API::

    validate(data, base_dir=None) -> dict     # new normalized dict, or SceneError
    problems(data, base_dir=None) -> list     # [(path, message), ...], [] = valid
    load(path) -> dict                        # read JSON + validate(base_dir=parent of path)
    dumps(scene) -> str
    dump(scene, path)                         # atomic write
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np

from .errors import SceneError

FORMAT = "functional-clouds"
VERSION = 1

# limits ("absurd" sizes are rejected)
MAX_COORD = 1e9          # positions, offsets, matrix entries, bounds
MIN_SIZE = 1e-9          # radii, sizes
MAX_SIZE = 1e9
MIN_EDGE = 1e-9          # a soft edge's width in units of F (below: use 0, a hard edge)
MIN_FOV = 1e-3           # degrees (a 3.6 arc-second field)
MAX_ASPECT = 1e5         # largest / smallest radius of one quadric, singular value of a matrix
MAX_COEFF = 1e12         # general quadric coefficients
MAX_AMPLITUDE = 1e9
MAX_DENSITY = 1e6
MAX_DIST = 1e12          # far plane, fog distances, max_step, edge width
MAX_DIM = 32768
MAX_PIXELS = 2 ** 28
MAX_SEED = 2 ** 63 - 1
GRID_MIN_DIM = 2
GRID_MAX_DIM = 1024

PRIMITIVE_TYPES = ("cone", "cylinder", "ellipsoid", "general", "hyperboloid", "paraboloid", "plane")
UNBOUNDED_PRIMITIVES = ("cylinder", "cone", "paraboloid", "hyperboloid", "plane")
COEFF_KEYS = ("xx", "yy", "zz", "xy", "xz", "yz", "x", "y", "z", "c")
LEAF_TILES = (1, 2, 4, 8, 16, 32)

_BAD = object()   # returned by checkers after they recorded a problem


class _NonFinite:
    """Stands for a NaN / Infinity / -Infinity token found by the JSON parser."""

    __slots__ = ("token",)

    def __init__(self, token):
        self.token = token

    def __repr__(self):
        return self.token


class _JSONObject(dict):
    """A JSON object as parsed by :func:`load`; remembers duplicate keys."""

    duplicates = ()


def _object_pairs(pairs):
    obj = _JSONObject()
    dups = []
    for k, v in pairs:
        if k in obj:
            dups.append(k)
        obj[k] = v
    if dups:
        obj.duplicates = tuple(dups)
    return obj


# ---------------------------------------------------------------------------
# formatting helpers

def _join(path, key):
    return f"{path}.{key}" if path else str(key)


def _idx(path, i):
    return f"{path}[{i}]"


def _fmt(x):
    """Short human form of a number: 1e9 -> '1e9', 0.5 -> '0.5', 3 -> '3'."""
    if isinstance(x, numbers.Integral):
        s = str(int(x))
        return s if len(s) <= 24 else f"{s[:8]}... ({len(s)} digits)"
    x = float(x)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    if x.is_integer() and abs(x) < 1e6:
        return str(int(x))
    s = format(x, ".12g")
    return s.replace("e+0", "e").replace("e-0", "e-").replace("e+", "e")


def _describe(v):
    """What was found, for 'expected X, got Y' messages."""
    if isinstance(v, _NonFinite):
        return v.token
    if v is None:
        return "null"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, numbers.Real):
        return _fmt(v)
    if isinstance(v, str):
        s = json.dumps(v, ensure_ascii=False)
        return s if len(s) <= 60 else s[:57] + '..."'
    if isinstance(v, Mapping):
        return "an object"
    if isinstance(v, (list, tuple)):
        s = "[" + ", ".join(_describe(x) for x in v[:8]) + (", ...]" if len(v) > 8 else "]")
        return s if len(s) <= 60 else f"a list of {len(v)} items"
    return f"a {type(v).__name__}"


def _is_real(v):
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _is_int(v):
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


def _is_finite_real(v):
    if not _is_real(v):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an integer too large for a float
        return False


def _range_desc(lo, hi, lo_open, hi_open, integer):
    noun = "an integer" if integer else "a number"
    if lo is not None and hi is not None:
        if integer and not lo_open and not hi_open:
            return f"{noun} in {_fmt(lo)}..{_fmt(hi)}"
        return f"{noun} in {'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{noun} {'>' if lo_open else '≥'} {_fmt(lo)}"
    if hi is not None:
        return f"{noun} {'<' if hi_open else '≤'} {_fmt(hi)}"
    return f"{'an integer' if integer else 'a finite number'}"


# ---------------------------------------------------------------------------
# the checker

class _Checker:
    def __init__(self, base_dir):
        self.base_dir = Path(base_dir) if base_dir is not None else None
        self.problems = []

    def add(self, path, message):
        self.problems.append((path, message))

    # -- structure ---------------------------------------------------------
    def obj(self, v, path, allowed, required=(), what="an object"):
        """Check that v is an object with only `allowed` keys and all `required` ones."""
        if not isinstance(v, Mapping):
            self.add(path, f"expected {what}, got {_describe(v)}")
            return None
        for k in getattr(v, "duplicates", ()):
            self.add(_join(path, k), "duplicate key")
        allowed_sorted = sorted(allowed)
        for k in v:
            if k not in allowed:
                msg = f"unknown key (expected one of: {', '.join(allowed_sorted)})"
                if isinstance(k, str):
                    close = difflib.get_close_matches(k, allowed_sorted, n=1)
                    if close:
                        msg += f'; did you mean "{close[0]}"?'
                self.add(_join(path, k), msg)
        for k in required:
            if k not in v:
                self.add(_join(path, k), "required key is missing")
        return v

    def choice(self, v, path, options):
        """A string from `options`."""
        if not isinstance(v, str) or v not in options:
            opts = ", ".join(f'"{o}"' for o in options)
            self.add(path, f"must be one of: {opts}, got {_describe(v)}")
            return _BAD
        return v

    def string(self, v, path):
        if not isinstance(v, str):
            self.add(path, f"expected a string, got {_describe(v)}")
            return _BAD
        return v

    def boolean(self, v, path):
        if not isinstance(v, (bool, np.bool_)):
            self.add(path, f"expected true or false, got {_describe(v)}")
            return _BAD
        return bool(v)

    def num(self, v, path, lo=None, hi=None, lo_open=False, hi_open=False, integer=False, absurd=None):
        """A finite number (or integer) within the given range.

        `absurd` is an extra sanity limit on the magnitude, reported separately.
        """
        desc = _range_desc(lo, hi, lo_open, hi_open, integer)
        if isinstance(v, _NonFinite) or (_is_real(v) and not _is_int(v) and not math.isfinite(float(v))):
            self.add(path, f"expected {desc}, got {_describe(v)} (non-finite numbers are not allowed)")
            return _BAD
        ok_type = _is_int(v) if integer else _is_real(v)
        if not ok_type:
            self.add(path, f"expected {desc}, got {_describe(v)}")
            return _BAD
        try:
            x = int(v) if integer else float(v)
        except OverflowError:
            self.add(path, f"must be {desc}, got an integer too large for a float")
            return _BAD
        if ((lo is not None and (x <= lo if lo_open else x < lo))
                or (hi is not None and (x >= hi if hi_open else x > hi))):
            self.add(path, f"must be {desc}, got {_describe(v)}")
            return _BAD
        if absurd is not None and abs(x) > absurd:
            self.add(path, f"must be at most {_fmt(absurd)} in magnitude (absurd size), got {_describe(v)}")
            return _BAD
        return x

    def at_least(self, x, least, path, zero=None):
        """x (a number from num, or _BAD) unless it is below least, an absurd size; zero (what
        0 means, optional): 0 is allowed too."""
        if x is not _BAD and x < least and not (zero and x == 0):
            either = f"0 ({zero}) or " if zero else ""
            self.add(path, f"must be {either}at least {_fmt(least)} (absurd size), got {_fmt(x)}")
            return _BAD
        return x

    def vec(self, v, path, n, desc, pred=None, absmax=MAX_COORD):
        """A list of n finite numbers, each satisfying pred; message 'must be <desc>'."""
        if not isinstance(v, (list, tuple)):
            self.add(path, f"must be {desc}, got {_describe(v)}")
            return _BAD
        if len(v) != n or not all(_is_finite_real(x) for x in v):
            nonfinite = any(isinstance(x, _NonFinite) or (_is_real(x) and not _is_int(x) and not math.isfinite(float(x)))
                            for x in v)
            self.add(path, f"must be {desc}" + (" (non-finite numbers are not allowed)" if nonfinite else ""))
            return _BAD
        out = [float(x) for x in v]
        if pred is not None and not all(pred(x) for x in out):
            self.add(path, f"must be {desc}")
            return _BAD
        if absmax is not None and any(abs(x) > absmax for x in out):
            self.add(path, f"must be {desc} with magnitude ≤ {_fmt(absmax)} (absurd size)")
            return _BAD
        return out

    def point(self, v, path):
        return self.vec(v, path, 3, "3 numbers")

    def nonzero3(self, v, path):
        out = self.vec(v, path, 3, "3 numbers, not all zero")
        if out is not _BAD and not any(out):
            self.add(path, "must be 3 numbers, not all zero")
            return _BAD
        return out

    def radii(self, v, path, n, shape=False):
        out = self.vec(v, path, n, f"{n} positive numbers", lambda x: x > 0, absmax=None)
        if out is not _BAD and any(x < MIN_SIZE or x > MAX_SIZE for x in out):
            self.add(path, f"must be {n} numbers in [{_fmt(MIN_SIZE)}, {_fmt(MAX_SIZE)}] (absurd size)")
            return _BAD
        if shape and out is not _BAD and max(out) > MAX_ASPECT * min(out):
            # 1 / r^2 spread wider than 1e10 leaves the quadric's shape to round-off (an
            # ellipsoid 1e6 times longer than wide read as unbounded; its image was NaN)
            self.add(path, f"the largest radius may be at most {_fmt(MAX_ASPECT)} times the smallest, "
                           f"got {_fmt(max(out))} and {_fmt(min(out))} (for a longer shape use a "
                           "cylinder with bounds, for a thinner one a smaller density)")
            return _BAD
        return out

    def color(self, v, path):
        return self.vec(v, path, 3, "3 numbers ≥ 0 (linear RGB)", lambda x: x >= 0)

    def unit_color(self, v, path):
        return self.vec(v, path, 3, "3 numbers in [0, 1]", lambda x: 0 <= x <= 1, absmax=None)

    def color_or_ramp(self, v, path, unit):
        if isinstance(v, Mapping):
            return self.ramp(v, path, unit)
        return self.unit_color(v, path) if unit else self.color(v, path)

    def ramp(self, v, path, unit):
        self.obj(v, path, {"ramp"}, ("ramp",))
        if "ramp" not in v:
            return _BAD
        rp = _join(path, "ramp")
        stops = v["ramp"]
        if not isinstance(stops, (list, tuple)) or not stops:
            self.add(rp, f"expected a non-empty list of [t, [r, g, b]] stops, got {_describe(stops)}")
            return _BAD
        out, prev, bad = [], None, False
        for i, stop in enumerate(stops):
            sp = _idx(rp, i)
            if not isinstance(stop, (list, tuple)) or len(stop) != 2:
                self.add(sp, f"expected a stop [t, [r, g, b]], got {_describe(stop)}")
                bad = True
                continue
            t = self.num(stop[0], _idx(sp, 0), 0.0, 1.0)
            c = self.unit_color(stop[1], _idx(sp, 1)) if unit else self.color(stop[1], _idx(sp, 1))
            if t is not _BAD and prev is not None and t < prev:
                self.add(_idx(sp, 0), f"stops must be in non-decreasing t order; got {_fmt(t)} after {_fmt(prev)}")
                bad = True
            if t is _BAD or c is _BAD:
                bad = True
                continue
            prev = t
            out.append([t, c])
        return _BAD if bad else {"ramp": out}

    def mat4(self, v, path):
        """4x4 row-major affine matrix, last row [0,0,0,1], invertible upper 3x3."""
        desc = "must be a 4x4 matrix: a list of 4 rows of 4 finite numbers (row-major)"
        if not (isinstance(v, (list, tuple)) and len(v) == 4
                and all(isinstance(r, (list, tuple)) and len(r) == 4 for r in v)):
            self.add(path, f"{desc}, got {_describe(v)}")
            return _BAD
        if not all(_is_finite_real(x) for r in v for x in r):
            self.add(path, desc)
            return _BAD
        m = [[float(x) for x in r] for r in v]
        if any(abs(x) > MAX_COORD for r in m for x in r):
            self.add(path, f"matrix entries must have magnitude ≤ {_fmt(MAX_COORD)} (absurd size)")
            return _BAD
        if m[3] != [0.0, 0.0, 0.0, 1.0]:
            self.add(path, f"last row must be [0, 0, 0, 1], got {_describe(v[3])}")
            return _BAD
        a = np.array([r[:3] for r in m[:3]])
        norms = np.linalg.norm(a, axis=0)
        if np.any(norms == 0) or abs(np.linalg.det(a)) / float(np.prod(norms)) < 1e-9:
            self.add(path, "must be invertible (its upper 3x3 part is singular)")
            return _BAD
        sv = np.linalg.svd(a, compute_uv=False)
        if sv[0] > MAX_ASPECT * sv[-1]:
            # (found by fuzzing: a shear of 1e6 made a 6-pixel render take 2 minutes, its steps
            # sized for the thin direction along a million units of the long one)
            self.add(path, f"its scale along one direction may be at most {_fmt(MAX_ASPECT)} times "
                           f"another's, got {_fmt(float(sv[0]))} and {_fmt(float(sv[-1]))} "
                           "(its upper 3x3 part's largest and smallest singular values)")
            return _BAD
        return m

    def get(self, d, key, default):
        return d[key] if key in d else default


# ---------------------------------------------------------------------------
# sections

def _identity():
    return [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


def look_at_matrix(position, look_at, up=(0.0, 0.0, 1.0)):
    """Camera-to-world matrix (Blender convention: looks down local -Z, local +Y up).

    Columns are right, true up, back (= -forward), position.  Raises ValueError when
    look_at == position or up is parallel to the view direction.
    """
    p = np.asarray(position, dtype=float)
    f = np.asarray(look_at, dtype=float) - p
    fn = np.linalg.norm(f)
    if not fn > 0:
        raise ValueError("look_at must differ from position")
    f = f / fn
    u = np.asarray(up, dtype=float)
    un = np.linalg.norm(u)
    if not un > 0:
        raise ValueError("up must not be zero")
    r = np.cross(f, u / un)
    rn = np.linalg.norm(r)
    if rn < 1e-9:
        raise ValueError("up is parallel to the view direction")
    r = r / rn
    tu = np.cross(r, f)
    b = -f
    m = [[float(r[i]) + 0.0, float(tu[i]) + 0.0, float(b[i]) + 0.0, float(p[i]) + 0.0] for i in range(3)]
    m.append([0.0, 0.0, 0.0, 1.0])
    return m


_CAMERA_COMMON = {"type", "width", "height", "near", "far", "shift", "position", "look_at", "up", "matrix_world"}


def _camera(c, v, path="camera"):
    if not isinstance(v, Mapping):
        c.add(path, f"expected an object, got {_describe(v)}")
        return _BAD
    ctype = c.choice(v.get("type"), _join(path, "type"), ("perspective", "orthographic")) \
        if "type" in v else _BAD
    if "type" not in v:
        c.add(_join(path, "type"), "required key is missing")
    if ctype == "perspective":
        allowed, required = _CAMERA_COMMON | {"fov_y_deg"}, ("type", "fov_y_deg", "width", "height")
    elif ctype == "orthographic":
        allowed, required = _CAMERA_COMMON | {"ortho_height"}, ("type", "ortho_height", "width", "height")
    else:
        allowed, required = _CAMERA_COMMON | {"fov_y_deg", "ortho_height"}, ("width", "height")
    c.obj(v, path, allowed, required)
    out = {"type": ctype}
    ok = ctype is not _BAD
    if ctype == "perspective" and "fov_y_deg" in v:
        out["fov_y_deg"] = c.at_least(c.num(v["fov_y_deg"], _join(path, "fov_y_deg"), 0.0, 180.0,
                                            True, True), MIN_FOV, _join(path, "fov_y_deg"))
    if ctype == "orthographic" and "ortho_height" in v:
        out["ortho_height"] = c.num(v["ortho_height"], _join(path, "ortho_height"), 0.0, lo_open=True, absurd=MAX_SIZE)
    for key in ("width", "height"):
        if key in v:
            out[key] = c.num(v[key], _join(path, key), 1, integer=True, absurd=MAX_DIM)
    if out.get("width", _BAD) is not _BAD and out.get("height", _BAD) is not _BAD:
        if out["width"] * out["height"] > MAX_PIXELS:
            c.add(path, f"width*height must be ≤ 2**28 ({MAX_PIXELS}), got {out['width'] * out['height']}")
            ok = False
    near = c.get(v, "near", 0.01)
    if ctype == "orthographic":
        out["near"] = c.num(near, _join(path, "near"), 0.0, absurd=MAX_DIST)
    else:
        out["near"] = c.num(near, _join(path, "near"), 0.0, lo_open=True, absurd=MAX_DIST)
    out["far"] = c.num(c.get(v, "far", 1000.0), _join(path, "far"), 0.0, lo_open=True, absurd=MAX_DIST)
    if out["near"] is not _BAD and out["far"] is not _BAD and not out["far"] > out["near"]:
        c.add(_join(path, "far"), f"must be greater than near ({_fmt(out['near'])}), got {_fmt(out['far'])}")
        ok = False
    out["shift"] = c.vec(c.get(v, "shift", [0.0, 0.0]), _join(path, "shift"), 2, "2 numbers", absmax=1e3)

    has_pos = any(k in v for k in ("position", "look_at", "up"))
    if "matrix_world" in v and has_pos:
        c.add(path, "give either matrix_world or position + look_at (+ up), not both")
        ok = False
    elif "matrix_world" in v:
        out["matrix_world"] = c.mat4(v["matrix_world"], _join(path, "matrix_world"))
    elif has_pos:
        pos = c.point(v["position"], _join(path, "position")) if "position" in v else _BAD
        tgt = c.point(v["look_at"], _join(path, "look_at")) if "look_at" in v else _BAD
        for k in ("position", "look_at"):
            if k not in v:
                c.add(_join(path, k), "required key is missing (position and look_at go together)")
        up = c.nonzero3(v["up"], _join(path, "up")) if "up" in v else [0.0, 0.0, 1.0]
        if _BAD in (pos, tgt, up):
            ok = False
        else:
            try:
                out["matrix_world"] = look_at_matrix(pos, tgt, up)
            except ValueError as e:
                p = _join(path, "look_at") if "look_at must" in str(e) else _join(path, "up")
                c.add(p, str(e))
                ok = False
    else:
        c.add(path, "needs a placement: matrix_world, or position + look_at (+ up)")
        ok = False
    if not ok or any(x is _BAD for x in out.values()):
        return _BAD
    return out


def _coefficients(c, v, path):
    c.obj(v, path, set(COEFF_KEYS), what="an object of quadric coefficients (xx, yy, zz, xy, xz, yz, x, y, z, c)")
    if not isinstance(v, Mapping):
        return _BAD
    out, bad = {}, False
    for k in COEFF_KEYS:
        x = c.num(v[k], _join(path, k), absurd=MAX_COEFF) if k in v else 0.0
        bad |= x is _BAD
        out[k] = x
    if bad:
        return _BAD
    if not any(out.values()):
        c.add(path, "at least one coefficient must be non-zero")
        return _BAD
    return out


def quadric_matrix(coeffs):
    """The symmetric 3x3 matrix of the quadratic part of general coefficients."""
    k = coeffs
    return np.array([[k["xx"], k["xy"] / 2, k["xz"] / 2],
                     [k["xy"] / 2, k["yy"], k["yz"] / 2],
                     [k["xz"] / 2, k["yz"] / 2, k["zz"]]], dtype=float)


def _positive_definite(a):
    w = np.linalg.eigvalsh(a)
    return bool(w.min() > 0 and w.min() > 1e-12 * np.abs(w).max())


_PRIM_KEYS = {
    "ellipsoid": ({"type", "radii"}, ("type", "radii")),
    "cylinder": ({"type", "radii"}, ("type", "radii")),
    "cone": ({"type", "radii"}, ("type", "radii")),
    "paraboloid": ({"type", "radii"}, ("type", "radii")),
    "hyperboloid": ({"type", "radii", "sheets"}, ("type", "radii", "sheets")),
    "plane": ({"type", "normal", "offset"}, ("type", "normal", "offset")),
    "general": ({"type", "coefficients"}, ("type", "coefficients")),
}


def _kind(c, v, path, what, kinds):
    """The "type" of an object that must have one of kinds, or _BAD after reporting."""
    if not isinstance(v, Mapping):
        c.add(path, f"expected {what}, got {_describe(v)}")
        return _BAD
    if "type" not in v:
        c.add(_join(path, "type"), "required key is missing")
        return _BAD
    return c.choice(v["type"], _join(path, "type"), kinds)


def _primitive(c, v, path):
    """Returns (normalized primitive or _BAD, bounded: bool|None)."""
    t = _kind(c, v, path, 'an object with a "type"', PRIMITIVE_TYPES)
    if t is _BAD:
        return _BAD, None
    allowed, required = _PRIM_KEYS[t]
    c.obj(v, path, allowed, required)
    out = {"type": t}
    bounded = t not in UNBOUNDED_PRIMITIVES
    if t in ("ellipsoid", "hyperboloid") and "radii" in v:
        out["radii"] = c.radii(v["radii"], _join(path, "radii"), 3, shape=True)
    elif t in ("cylinder", "cone", "paraboloid") and "radii" in v:
        out["radii"] = c.radii(v["radii"], _join(path, "radii"), 2, shape=True)
    if t == "hyperboloid" and "sheets" in v:
        s = v["sheets"]
        if not _is_int(s) or s not in (1, 2):
            c.add(_join(path, "sheets"), f"must be 1 or 2, got {_describe(s)}")
            out["sheets"] = _BAD
        else:
            out["sheets"] = int(s)
    if t == "plane":
        if "normal" in v:
            out["normal"] = c.nonzero3(v["normal"], _join(path, "normal"))
        if "offset" in v:
            out["offset"] = c.num(v["offset"], _join(path, "offset"), absurd=MAX_COORD)
    if t == "general" and "coefficients" in v:
        co = _coefficients(c, v["coefficients"], _join(path, "coefficients"))
        out["coefficients"] = co
        if co is not _BAD:
            bounded = _positive_definite(quadric_matrix(co))
    if any(x is _BAD for x in out.values()) or any(k not in out for k in required):
        return _BAD, bounded
    return out, bounded


def _perturbation(c, v, path):
    """Returns (normalized perturbation or _BAD, support_unbounded_and_negative: bool)."""
    if not isinstance(v, Mapping):
        c.add(path, f"expected an object, got {_describe(v)}")
        return _BAD, False
    if "quadric" in v and ("center" in v or "radii" in v):
        c.obj(v, path, {"center", "radii", "quadric", "amplitude"}, ("amplitude",))
        c.add(path, "give either center + radii or quadric, not both")
        return _BAD, False
    out = {}
    if "quadric" in v:
        c.obj(v, path, {"quadric", "amplitude"}, ("quadric", "amplitude"))
        out["quadric"] = _coefficients(c, v["quadric"], _join(path, "quadric"))
    else:
        c.obj(v, path, {"center", "radii", "amplitude"}, ("center", "radii", "amplitude"))
        if "center" in v:
            out["center"] = c.point(v["center"], _join(path, "center"))
        if "radii" in v:
            out["radii"] = c.radii(v["radii"], _join(path, "radii"), 3, shape=True)
        if "center" not in v or "radii" not in v:
            return _BAD, False
    if "amplitude" not in v:
        return _BAD, False
    out["amplitude"] = c.num(v["amplitude"], _join(path, "amplitude"), absurd=MAX_AMPLITUDE)
    if any(x is _BAD for x in out.values()):
        return _BAD, False
    risky = False
    if "quadric" in out and out["amplitude"] < 0:
        # acts where Q_i > 0; that region is bounded only if -A is positive definite
        risky = not _positive_definite(-quadric_matrix(out["quadric"]))
    return out, risky


def _bounds(c, v, path):
    if v is None:
        return None
    c.obj(v, path, {"min", "max"}, ("min", "max"), what="an object {\"min\": [x, y, z], \"max\": [x, y, z]} or null")
    if not isinstance(v, Mapping) or "min" not in v or "max" not in v:
        return _BAD
    lo = c.point(v["min"], _join(path, "min"))
    hi = c.point(v["max"], _join(path, "max"))
    if lo is _BAD or hi is _BAD:
        return _BAD
    if not all(a < b for a, b in zip(lo, hi)):
        c.add(path, "min must be less than max in every component")
        return _BAD
    return {"min": lo, "max": hi}


def _texture(c, v, path):
    if v is None:
        return None
    t = _kind(c, v, path, "a texture object or null", ("noise", "grid"))
    if t is _BAD:
        return _BAD
    g = lambda k, d: c.get(v, k, d)  # noqa: E731
    if t == "noise":
        c.obj(v, path, {"type", "seed", "frequency", "octaves", "gain", "lacunarity", "offset", "stretch",
                        "resolution"})
        out = {
            "type": "noise",
            "seed": c.num(g("seed", 0), _join(path, "seed"), 0, integer=True, absurd=MAX_SEED),
            "frequency": c.num(g("frequency", 1.0), _join(path, "frequency"), 0.0, lo_open=True, absurd=MAX_SIZE),
            "octaves": c.num(g("octaves", 4), _join(path, "octaves"), 1, 12, integer=True),
            "gain": c.num(g("gain", 0.5), _join(path, "gain"), 0.0, 1.0),
            "lacunarity": c.num(g("lacunarity", 2.0), _join(path, "lacunarity"), 1.0, absurd=1e3),
            "offset": c.point(g("offset", [0.0, 0.0, 0.0]), _join(path, "offset")),
            "stretch": c.radii(g("stretch", [1.0, 1.0, 1.0]), _join(path, "stretch"), 3),
            "resolution": c.num(g("resolution", 64), _join(path, "resolution"), 8, 512, integer=True),
        }
    else:
        c.obj(v, path, {"type", "file", "size", "wrap"}, ("type", "file", "size"))
        out = {"type": "grid"}
        out["file"] = _grid_file(c, v["file"], _join(path, "file")) if "file" in v else _BAD
        out["size"] = c.radii(v["size"], _join(path, "size"), 3) if "size" in v else _BAD
        out["wrap"] = c.choice(g("wrap", "repeat"), _join(path, "wrap"), ("repeat", "clamp"))
    if any(x is _BAD for x in out.values()):
        return _BAD
    return out


def _grid_file(c, f, path):
    if not isinstance(f, str) or not f:
        c.add(path, f"expected a relative path to a .npy file, got {_describe(f)}")
        return _BAD
    if (PurePosixPath(f).is_absolute() or PureWindowsPath(f).is_absolute()
            or PureWindowsPath(f).drive or f.startswith(("/", "\\"))):
        c.add(path, f"must be a relative path (relative to the scene file's directory), got absolute path {_describe(f)}")
        return _BAD
    if not f.lower().endswith(".npy"):
        c.add(path, f"must name a .npy file, got {_describe(f)}")
        return _BAD
    if c.base_dir is not None:
        msg = check_grid_file(c.base_dir / f)
        if msg:
            c.add(path, msg)
            return _BAD
    return f


def check_grid_file(p):
    """Problem with a texture grid file, or None: exists, 3-D, dims 2..1024, finite, in [0, 1]."""
    p = Path(p)
    if not p.is_file():
        return f"file not found: {str(p)!r}"
    try:
        a = np.load(p, allow_pickle=False, mmap_mode="r")
    except Exception as e:  # ValueError for pickled/object arrays, OSError, ...
        return f"cannot load {str(p)!r} as a .npy array (allow_pickle=False): {e}"
    if not isinstance(a, np.ndarray):
        return f"{str(p)!r} is not a single .npy array"
    if a.ndim != 3:
        return f"grid must be a 3-D array, got shape {tuple(a.shape)}"
    if any(d < GRID_MIN_DIM or d > GRID_MAX_DIM for d in a.shape):
        return f"grid dimensions must each be in {GRID_MIN_DIM}..{GRID_MAX_DIM}, got shape {tuple(a.shape)}"
    if a.dtype.kind not in "fiu":
        return f"grid must hold real numbers, got dtype {a.dtype}"
    lo, hi = math.inf, -math.inf
    for k in range(a.shape[0]):
        s = np.asarray(a[k], dtype=np.float64)
        if not np.all(np.isfinite(s)):
            return "grid values must be finite (found NaN or Infinity)"
        lo, hi = min(lo, float(s.min())), max(hi, float(s.max()))
    if lo < 0 or hi > 1:
        return f"grid values must be in [0, 1], found range [{_fmt(lo)}, {_fmt(hi)}]"
    return None


_VOLUME_KEYS = {"type", "density", "edge", "albedo", "emission", "texture", "texture_mode",
                "phase_g", "phase_g2", "phase_blend"}
_SURFACE_KEYS = {"type", "color", "shading", "ambient", "diffuse", "specular", "shininess"}


def _material(c, v, path):
    t = _kind(c, v, path, "a material object", ("volume", "surface"))
    if t is _BAD:
        return _BAD
    g = lambda k, d: c.get(v, k, d)  # noqa: E731
    p = lambda k: _join(path, k)  # noqa: E731
    if t == "volume":
        c.obj(v, path, _VOLUME_KEYS, ("type", "density"))
        out = {
            "type": "volume",
            "density": c.num(v["density"], p("density"), 0.0, absurd=MAX_DENSITY) if "density" in v else _BAD,
            # (an edge of 5e-324 divided F into infinities: the image was NaN)
            "edge": c.at_least(c.num(g("edge", 0.0), p("edge"), 0.0, absurd=MAX_DIST), MIN_EDGE,
                               p("edge"), zero="a hard edge"),
            "albedo": c.color_or_ramp(g("albedo", [1.0, 1.0, 1.0]), p("albedo"), unit=True),
            "emission": c.color(g("emission", [0.0, 0.0, 0.0]), p("emission")),
            "texture": _texture(c, g("texture", None), p("texture")),
            "texture_mode": c.choice(g("texture_mode", "proportional"), p("texture_mode"),
                                     ("proportional", "inverse")),
            "phase_g": c.num(g("phase_g", 0.0), p("phase_g"), -1.0, 1.0, True, True),
            "phase_g2": c.num(g("phase_g2", 0.0), p("phase_g2"), -1.0, 1.0, True, True),
            "phase_blend": c.num(g("phase_blend", 0.0), p("phase_blend"), 0.0, 1.0),
        }
    else:
        c.obj(v, path, _SURFACE_KEYS, ("type",))
        out = {
            "type": "surface",
            "color": c.color_or_ramp(g("color", [1.0, 1.0, 1.0]), p("color"), unit=False),
            "shading": c.choice(g("shading", "flat"), p("shading"), ("flat", "phong")),
            "ambient": c.num(g("ambient", 0.1), p("ambient"), 0.0, absurd=1e6),
            "diffuse": c.num(g("diffuse", 0.8), p("diffuse"), 0.0, absurd=1e6),
            "specular": c.num(g("specular", 0.2), p("specular"), 0.0, absurd=1e6),
            "shininess": c.num(g("shininess", 32.0), p("shininess"), 0.0, lo_open=True, absurd=1e6),
        }
    if any(x is _BAD for x in out.values()):
        return _BAD
    return out


_OBJECT_KEYS = {"name", "matrix_world", "primitive", "perturbations", "bounds", "material"}


def _object(c, v, path, i):
    if c.obj(v, path, _OBJECT_KEYS, ("primitive", "material")) is None:
        return _BAD
    out = {}
    out["name"] = c.string(v["name"], _join(path, "name")) if "name" in v else f"object{i}"
    out["matrix_world"] = c.mat4(v["matrix_world"], _join(path, "matrix_world")) \
        if "matrix_world" in v else _identity()
    prim, bounded = _primitive(c, v["primitive"], _join(path, "primitive")) if "primitive" in v else (_BAD, None)
    out["primitive"] = prim
    perts, risky = [], []
    pv = c.get(v, "perturbations", [])
    pp = _join(path, "perturbations")
    if not isinstance(pv, (list, tuple)):
        c.add(pp, f"expected a list of perturbations, got {_describe(pv)}")
        perts = _BAD
    else:
        for j, pj in enumerate(pv):
            pn, rk = _perturbation(c, pj, _idx(pp, j))
            if pn is _BAD:
                perts = _BAD
            elif perts is not _BAD:
                perts.append(pn)
            if rk:
                risky.append(j)
    out["perturbations"] = perts
    out["bounds"] = _bounds(c, c.get(v, "bounds", None), _join(path, "bounds"))
    if out["bounds"] is None:
        if bounded is False and prim is not _BAD:
            c.add(_join(path, "bounds"),
                  f'required: the {prim["type"]} primitive is unbounded'
                  + (" (its quadratic part is not positive definite)" if prim["type"] == "general" else ""))
        for j in risky:
            c.add(_join(path, "bounds"),
                  f"required: perturbations[{j}] has a negative amplitude and an unbounded quadric "
                  "(the object would be unbounded)")
    out["material"] = _material(c, v["material"], _join(path, "material")) if "material" in v else _BAD
    if any(x is _BAD for x in out.values()):
        return _BAD
    return out


def _light(c, v, path):
    t = _kind(c, v, path, "a light object", ("ambient", "sun", "point"))
    if t is _BAD:
        return _BAD
    g = lambda k, d: c.get(v, k, d)  # noqa: E731
    p = lambda k: _join(path, k)  # noqa: E731
    if t == "ambient":
        c.obj(v, path, {"type", "color", "occlusion"}, ("type", "color"))
        out = {"type": t,
               "color": c.color(v["color"], p("color")) if "color" in v else _BAD,
               "occlusion": c.boolean(g("occlusion", False), p("occlusion"))}
    elif t == "sun":
        c.obj(v, path, {"type", "direction", "color", "irradiance", "angle"}, ("type", "direction"))
        out = {"type": t,
               "direction": c.nonzero3(v["direction"], p("direction")) if "direction" in v else _BAD,
               "color": c.color(g("color", [1.0, 1.0, 1.0]), p("color")),
               "irradiance": c.num(g("irradiance", 1.0), p("irradiance"), 0.0, absurd=1e9),
               "angle": c.num(g("angle", 0.0), p("angle"), 0.0, math.pi, hi_open=True)}
    else:
        c.obj(v, path, {"type", "position", "color", "power", "radius"}, ("type", "position"))
        out = {"type": t,
               "position": c.point(v["position"], p("position")) if "position" in v else _BAD,
               "color": c.color(g("color", [1.0, 1.0, 1.0]), p("color")),
               "power": c.num(g("power", 1000.0), p("power"), 0.0, absurd=1e12),
               "radius": c.num(g("radius", 0.0), p("radius"), 0.0, absurd=MAX_SIZE)}
    if any(x is _BAD for x in out.values()):
        return _BAD
    return out


def _atmosphere(c, v, path="atmosphere"):
    if v is None:
        return None
    if c.obj(v, path, {"fog", "layers"}, what="an object or null") is None:
        return _BAD
    out = {"fog": None, "layers": None}
    fog = v.get("fog")
    if fog is not None:
        fp = _join(path, "fog")
        if c.obj(fog, fp, {"type", "color", "start", "end", "density"}, ("type", "color")) is None:
            out["fog"] = _BAD
        else:
            g = lambda k, d: c.get(fog, k, d)  # noqa: E731
            f = {"type": c.choice(fog["type"], _join(fp, "type"), ("linear", "exp", "exp2")) if "type" in fog else _BAD,
                 "color": c.color(fog["color"], _join(fp, "color")) if "color" in fog else _BAD,
                 "start": c.num(g("start", 0.0), _join(fp, "start"), 0.0, absurd=MAX_DIST),
                 "end": c.num(g("end", 100.0), _join(fp, "end"), 0.0, absurd=MAX_DIST),
                 "density": c.num(g("density", 0.01), _join(fp, "density"), 0.0, absurd=MAX_DENSITY)}
            if f["start"] is not _BAD and f["end"] is not _BAD and f["end"] < f["start"]:
                c.add(_join(fp, "end"), f"must be ≥ start ({_fmt(f['start'])}), got {_fmt(f['end'])}")
                f["end"] = _BAD
            out["fog"] = _BAD if any(x is _BAD for x in f.values()) else f
    layers = v.get("layers")
    if layers is not None:
        lp = _join(path, "layers")
        if not isinstance(layers, (list, tuple)) or len(layers) < 2:
            c.add(lp, f"expected a list of at least 2 layers, got {_describe(layers)}")
            out["layers"] = _BAD
        else:
            res, prev = [], None
            for i, la in enumerate(layers):
                ip = _idx(lp, i)
                if c.obj(la, ip, {"altitude", "color", "attenuation"}, ("altitude", "color", "attenuation")) is None:
                    res = _BAD
                    continue
                item = {"altitude": c.num(la["altitude"], _join(ip, "altitude"), absurd=MAX_COORD)
                        if "altitude" in la else _BAD,
                        "color": c.color(la["color"], _join(ip, "color")) if "color" in la else _BAD,
                        "attenuation": c.num(la["attenuation"], _join(ip, "attenuation"), 0.0, absurd=MAX_DENSITY)
                        if "attenuation" in la else _BAD}
                a = item["altitude"]
                if a is not _BAD and prev is not None and a < prev:
                    c.add(_join(ip, "altitude"),
                          f"altitudes must be non-decreasing; got {_fmt(a)} after {_fmt(prev)}")
                    item["altitude"] = _BAD
                if a is not _BAD:
                    prev = a
                if any(x is _BAD for x in item.values()):
                    res = _BAD
                elif res is not _BAD:
                    res.append(item)
            out["layers"] = res
    if any(x is _BAD for x in out.values()):
        return _BAD
    return out


def _render(c, v, path="render"):
    v = {} if v is None else v
    if c.obj(v, path, {"samples_per_pixel", "transmittance_epsilon", "tolerance", "max_step", "jitter",
                       "seed", "leaf_tile", "threads", "parallel", "multiple_scattering",
                       "adaptive_pixels"}) is None:
        return _BAD
    g = lambda k, d: c.get(v, k, d)  # noqa: E731
    p = lambda k: _join(path, k)  # noqa: E731
    out = {
        "samples_per_pixel": c.num(g("samples_per_pixel", 1), p("samples_per_pixel"), 1, 4096, integer=True),
        "transmittance_epsilon": c.num(g("transmittance_epsilon", 1e-3), p("transmittance_epsilon"), 0.0, 0.5),
        "tolerance": c.num(g("tolerance", 1e-3), p("tolerance"), 1e-6, 0.5),
        "max_step": None if g("max_step", None) is None
        else c.at_least(c.num(v["max_step"], p("max_step"), 0.0, lo_open=True, absurd=MAX_DIST),
                        MIN_SIZE, p("max_step")),
        "jitter": c.boolean(g("jitter", True), p("jitter")),
        "adaptive_pixels": c.boolean(g("adaptive_pixels", True), p("adaptive_pixels")),
        "seed": c.num(g("seed", 0), p("seed"), 0, integer=True, absurd=MAX_SEED),
        "leaf_tile": _BAD,
        "threads": c.num(g("threads", 0), p("threads"), 0, integer=True, absurd=65536),
        "parallel": c.choice(g("parallel", "auto"), p("parallel"), ("auto", "threads", "processes")),
    }
    ms = g("multiple_scattering", None)
    out["multiple_scattering"] = None
    if ms is not None:
        mp = p("multiple_scattering")
        if c.obj(ms, mp, {"octaves", "a", "b", "c"}) is None:
            out["multiple_scattering"] = _BAD
        else:
            out["multiple_scattering"] = {
                "octaves": c.num(c.get(ms, "octaves", 4), _join(mp, "octaves"), 1, 16, integer=True),
                "a": c.num(c.get(ms, "a", 0.5), _join(mp, "a"), 0.0, 1.0),
                "b": c.num(c.get(ms, "b", 0.5), _join(mp, "b"), 0.0, 1.0),
                "c": c.num(c.get(ms, "c", 0.5), _join(mp, "c"), 0.0, 1.0),
            }
    lt = g("leaf_tile", "auto")
    if lt == "auto":
        out["leaf_tile"] = "auto"
    elif _is_int(lt) and lt in LEAF_TILES:
        out["leaf_tile"] = int(lt)
    else:
        c.add(p("leaf_tile"), f"must be \"auto\" or one of {', '.join(map(str, LEAF_TILES))}, "
                              f"got {_describe(lt)}")
    if any(x is _BAD for x in out.values()):
        return _BAD
    return out


_TOP_KEYS = {"format", "version", "camera", "objects", "background", "film_transparent",
             "lights", "render", "atmosphere"}


def _scene(c, data):
    if not isinstance(data, Mapping):
        c.add("", f"expected a JSON object at the top level, got {_describe(data)}")
        return _BAD
    c.obj(data, "", _TOP_KEYS, ("format", "version", "camera", "objects"))
    if "format" in data and data["format"] != FORMAT:
        c.add("format", f'must be "{FORMAT}", got {_describe(data["format"])}')
    if "version" in data:
        ver = data["version"]
        if not _is_int(ver):
            c.add("version", f"expected the integer {VERSION}, got {_describe(ver)}")
        elif ver != VERSION:
            c.add("version", f"unsupported version {ver} (this renderer reads version {VERSION})")
    out = {"format": FORMAT, "version": VERSION}
    out["camera"] = _camera(c, data["camera"]) if "camera" in data else _BAD
    objs = data.get("objects", [])
    if not isinstance(objs, (list, tuple)):
        c.add("objects", f"expected a list of objects, got {_describe(objs)}")
        out["objects"] = _BAD
    else:
        out["objects"] = [_object(c, o, _idx("objects", i), i) for i, o in enumerate(objs)]
    out["background"] = c.color(data.get("background", [0.0, 0.0, 0.0]), "background")
    out["film_transparent"] = c.boolean(data.get("film_transparent", False), "film_transparent")
    lights = data.get("lights", [])
    if not isinstance(lights, (list, tuple)):
        c.add("lights", f"expected a list of lights, got {_describe(lights)}")
        out["lights"] = _BAD
    else:
        out["lights"] = [_light(c, li, _idx("lights", i)) for i, li in enumerate(lights)]
    out["render"] = _render(c, data.get("render"))
    out["atmosphere"] = _atmosphere(c, data.get("atmosphere"))
    return out


# ---------------------------------------------------------------------------
# public API

def problems(data, base_dir=None):
    """Every problem of a scene description as (json_path, message) pairs; [] when valid."""
    c = _Checker(base_dir)
    _scene(c, data)
    return list(c.problems)


def validate(data, base_dir=None):
    """Validate a scene description; return a NEW normalized dict or raise SceneError.

    Normalized: all defaults filled, numbers are Python float/int, vectors lists of
    floats, matrices 4 lists of 4 floats, camera placement always as matrix_world.
    If base_dir is given, texture grid files are resolved against it and checked.
    """
    c = _Checker(base_dir)
    out = _scene(c, data)
    if c.problems:
        path, msg = c.problems[0]
        raise SceneError(path, msg, problems=c.problems)
    return out


def loads(text, base_dir=None):
    """Parse JSON text (NaN/Infinity tokens are flagged, not accepted) and validate it."""
    return validate(_parse(text, "(string)"), base_dir=base_dir)


def _parse(text, name):
    try:
        return json.loads(text, parse_constant=_NonFinite, object_pairs_hook=_object_pairs)
    except json.JSONDecodeError as e:
        raise SceneError("(file)", f"{name}: invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    except RecursionError:
        raise SceneError("(file)", f"{name}: invalid JSON: nested too deeply") from None


def read(path):
    """Read and parse a scene file without validating it (for `problems`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise SceneError("(file)", f"scene file not found: {str(p)!r}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError("(file)", f"cannot read scene file {str(p)!r}: {e}") from None
    return _parse(text, str(p))


def load(path):
    """Read a scene file and validate it (texture files resolved next to it)."""
    data = read(path)
    return validate(data, base_dir=Path(path).resolve().parent)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def dumps(scene):
    """JSON text of a scene (indent 2); NaN/Infinity are refused (ValueError)."""
    return json.dumps(scene, indent=2, allow_nan=False, ensure_ascii=False, default=_json_default) + "\n"


def dump(scene, path):
    """Write a scene as JSON atomically: temp file in the same directory, fsync, os.replace.

    If serialization or writing fails, an existing file at `path` is left untouched.
    """
    path = Path(path)
    text = dumps(scene)
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename durable (POSIX); best effort
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
