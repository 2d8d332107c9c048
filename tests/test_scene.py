"""Scene description v1: validation rules, normalization, camera placement, load/dump."""

import copy
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

import fclouds
from fclouds import scene as S
from fclouds.errors import SceneError

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "scene-format.md"
SCHEMA = ROOT / "addon" / "render" / "schema" / "scene.schema.json"


def base():
    return {
        "format": "functional-clouds",
        "version": 1,
        "camera": {"type": "perspective", "fov_y_deg": 40, "width": 64, "height": 48,
                   "position": [0, -10, 0], "look_at": [0, 0, 0]},
        "objects": [
            {"primitive": {"type": "ellipsoid", "radii": [1, 2, 3]},
             "material": {"type": "volume", "density": 1}},
        ],
    }


def with_(change):
    d = base()
    change(d)
    return d


def obj0(d):
    return d["objects"][0]


def probs(d, base_dir=None):
    return S.problems(d, base_dir)


def assert_problem(d, path, phrase, base_dir=None):
    ps = probs(d, base_dir)
    hits = [m for p, m in ps if p == path]
    assert hits, f"no problem at {path!r}; got {ps}"
    assert any(phrase in m for m in hits), f"{phrase!r} not in {hits}"
    with pytest.raises(SceneError):
        S.validate(d, base_dir)


# ---------------------------------------------------------------------------
# valid scenes and normalization

def test_minimal_scene_normalized_defaults():
    n = S.validate(base())
    assert n["format"] == "functional-clouds" and n["version"] == 1
    cam = n["camera"]
    assert set(cam) == {"type", "fov_y_deg", "width", "height", "near", "far", "shift", "matrix_world"}
    assert cam["near"] == 0.01 and cam["far"] == 1000.0 and cam["shift"] == [0.0, 0.0]
    assert isinstance(cam["fov_y_deg"], float) and isinstance(cam["width"], int)
    o = n["objects"][0]
    assert o["name"] == "object0"
    assert o["matrix_world"] == [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
    assert o["perturbations"] == [] and o["bounds"] is None
    assert all(isinstance(x, float) for x in o["primitive"]["radii"])
    m = o["material"]
    assert m == {"type": "volume", "density": 1.0, "edge": 0.0, "albedo": [1.0, 1.0, 1.0],
                 "emission": [0.0, 0.0, 0.0], "texture": None, "texture_mode": "proportional",
                 "phase_g": 0.0, "phase_g2": 0.0, "phase_blend": 0.0}
    assert n["background"] == [0.0, 0.0, 0.0] and n["film_transparent"] is False
    assert n["lights"] == [] and n["atmosphere"] is None
    assert n["render"] == {"samples_per_pixel": 1, "transmittance_epsilon": 1e-3, "tolerance": 1e-3,
                           "max_step": None, "jitter": True, "seed": 0, "leaf_tile": "auto", "threads": 0,
                           "parallel": "auto", "adaptive_pixels": True,
                           "multiple_scattering": None}


def test_empty_objects_is_valid():
    n = S.validate(with_(lambda d: d.update(objects=[])))
    assert n["objects"] == []


def test_validate_returns_new_dict_and_does_not_mutate_input():
    d = base()
    before = copy.deepcopy(d)
    n = S.validate(d)
    assert d == before
    n["objects"][0]["primitive"]["radii"][0] = 99.0
    assert d["objects"][0]["primitive"]["radii"][0] == 1


def test_normalized_is_idempotent_for_rich_scene():
    d = full_doc_example()
    n = S.validate(d)
    assert S.validate(n) == n
    assert "position" not in n["camera"]


def test_every_number_is_python_float_or_int():
    d = with_(lambda d: obj0(d)["primitive"].update(radii=[np.float32(1), np.int64(2), 3]))
    n = S.validate(d)
    r = n["objects"][0]["primitive"]["radii"]
    assert all(type(x) is float for x in r)


# ---------------------------------------------------------------------------
# camera placement

def test_look_at_matrix_hand_computed():
    cam = S.validate(base())["camera"]
    m = np.array(cam["matrix_world"])
    assert m.shape == (4, 4)
    np.testing.assert_allclose(m[:3, 0], [1, 0, 0], atol=1e-12)    # right
    np.testing.assert_allclose(m[:3, 1], [0, 0, 1], atol=1e-12)    # true up
    np.testing.assert_allclose(m[:3, 2], [0, -1, 0], atol=1e-12)   # back
    np.testing.assert_allclose(m[:3, 3], [0, -10, 0], atol=1e-12)  # position
    np.testing.assert_allclose(m[3], [0, 0, 0, 1])
    # camera's local -Z maps to world +Y
    np.testing.assert_allclose(m[:3, :3] @ [0, 0, -1], [0, 1, 0], atol=1e-12)


def test_look_at_with_custom_up_and_oblique_view():
    d = with_(lambda d: d["camera"].update(position=[3, 3, 3], look_at=[0, 0, 0], up=[0, 0, 5]))
    m = np.array(S.validate(d)["camera"]["matrix_world"])
    f = -np.array([3, 3, 3]) / math.sqrt(27)
    np.testing.assert_allclose(-m[:3, 2], f, atol=1e-12)
    r = np.cross(f, [0, 0, 1]); r /= np.linalg.norm(r)
    np.testing.assert_allclose(m[:3, 0], r, atol=1e-12)
    np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
    assert m[:3, 1][2] > 0


def test_matrix_world_camera_kept_as_given_with_scale():
    mw = [[2, 0, 0, 1], [0, 0, -2, -10], [0, 2, 0, 0.5], [0, 0, 0, 1]]

    def ch(d):
        d["camera"] = {"type": "orthographic", "ortho_height": 5, "width": 10, "height": 10,
                       "near": 0, "matrix_world": mw}
    cam = S.validate(with_(ch))["camera"]
    assert cam["matrix_world"] == [[float(x) for x in r] for r in mw]
    assert cam["near"] == 0.0 and cam["ortho_height"] == 5.0


def test_camera_both_placements_is_error():
    d = with_(lambda d: d["camera"].update(matrix_world=S._identity()))
    assert_problem(d, "camera", "not both")


def test_camera_no_placement_is_error():
    d = with_(lambda d: [d["camera"].pop("position"), d["camera"].pop("look_at")])
    assert_problem(d, "camera", "needs a placement")


def test_camera_look_at_equal_position():
    d = with_(lambda d: d["camera"].update(look_at=[0, -10, 0]))
    assert_problem(d, "camera.look_at", "differ from position")


def test_camera_up_parallel():
    d = with_(lambda d: d["camera"].update(up=[0, 2, 0]))
    assert_problem(d, "camera.up", "parallel")


def test_camera_position_without_look_at():
    d = with_(lambda d: d["camera"].pop("look_at"))
    assert_problem(d, "camera.look_at", "required")


def test_camera_matrix_rules():
    d = with_(lambda d: [d["camera"].pop("position"), d["camera"].pop("look_at"),
                         d["camera"].update(matrix_world=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]])])
    assert_problem(d, "camera.matrix_world", "last row must be [0, 0, 0, 1]")
    d["camera"]["matrix_world"] = [[1, 0, 0, 0], [0, 1, 0, 0], [1, 1, 0, 0], [0, 0, 0, 1]]
    assert_problem(d, "camera.matrix_world", "invertible")
    d["camera"]["matrix_world"] = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    assert_problem(d, "camera.matrix_world", "4x4 matrix")


def test_camera_type_and_projection_params():
    assert_problem(with_(lambda d: d["camera"].update(type="fisheye")), "camera.type", "must be one of")
    assert_problem(with_(lambda d: d["camera"].pop("fov_y_deg")), "camera.fov_y_deg", "required")
    assert_problem(with_(lambda d: d["camera"].update(fov_y_deg=180)), "camera.fov_y_deg", "(0, 180)")
    assert_problem(with_(lambda d: d["camera"].update(fov_y_deg=0)), "camera.fov_y_deg", "(0, 180)")
    # (found by fuzzing: 1e-308 overflowed the pixel size to inf)
    assert_problem(with_(lambda d: d["camera"].update(fov_y_deg=1e-308)), "camera.fov_y_deg",
                   "at least 0.001")
    # (and a soft edge of 5e-324: F divided by it was inf, the image NaN; 1e-9 renders)
    assert_problem(with_(lambda d: obj0(d)["material"].update(edge=5e-324)),
                   "objects[0].material.edge", "must be 0 (a hard edge) or at least 1e-9")
    thin = S.validate(with_(lambda d: obj0(d)["material"].update(edge=1e-9)))
    thin["camera"].update(width=12, height=8)
    assert np.all(np.isfinite(fclouds.render_scene(thin).rgba))
    assert_problem(with_(lambda d: d["camera"].update(ortho_height=3)), "camera.ortho_height", "unknown key")

    def ortho(d, h):
        d["camera"].update(type="orthographic", ortho_height=h)
        d["camera"].pop("fov_y_deg")
    assert_problem(with_(lambda d: ortho(d, 0)), "camera.ortho_height", "> 0")
    assert_problem(with_(lambda d: ortho(d, 1e10)), "camera.ortho_height", "absurd")
    assert S.validate(with_(lambda d: ortho(d, 2)))["camera"]["ortho_height"] == 2.0


def test_camera_width_string_message_exact():
    d = with_(lambda d: d["camera"].update(width="640"))
    with pytest.raises(SceneError) as ei:
        S.validate(d)
    assert str(ei.value) == 'camera.width: expected an integer ≥ 1, got "640"'
    assert ei.value.path == "camera.width"


def test_camera_size_limits():
    assert_problem(with_(lambda d: d["camera"].update(height=0)), "camera.height", "≥ 1")
    assert_problem(with_(lambda d: d["camera"].update(width=64.0)), "camera.width", "expected an integer")
    assert_problem(with_(lambda d: d["camera"].update(width=40000)), "camera.width", "absurd")
    assert_problem(with_(lambda d: d["camera"].update(width=32768, height=32768)), "camera", "2**28")


def test_camera_near_far():
    assert_problem(with_(lambda d: d["camera"].update(near=0)), "camera.near", "> 0")
    assert_problem(with_(lambda d: d["camera"].update(near=5, far=5)), "camera.far", "greater than near")
    assert_problem(with_(lambda d: d["camera"].update(shift=[0, 0, 0])), "camera.shift", "must be 2 numbers")
    n = S.validate(with_(lambda d: d["camera"].update(shift=[0.1, -0.2], near=1, far=10)))
    assert n["camera"]["shift"] == [0.1, -0.2] and n["camera"]["far"] == 10.0


# ---------------------------------------------------------------------------
# types, NaN/Infinity, booleans, code strings

def test_bool_is_not_a_number():
    assert_problem(with_(lambda d: obj0(d)["material"].update(density=True)),
                   "objects[0].material.density", "got true")
    assert_problem(with_(lambda d: obj0(d)["primitive"].update(radii=[1, True, 1])),
                   "objects[0].primitive.radii", "must be 3 positive numbers")
    assert_problem(with_(lambda d: d["camera"].update(width=True)), "camera.width", "expected an integer")
    assert_problem(with_(lambda d: d.update(version=True)), "version", "got true")


def test_number_is_not_a_bool():
    assert_problem(with_(lambda d: d.update(film_transparent=1)), "film_transparent", "expected true or false")


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_nan_infinity_tokens_rejected_on_load(tmp_path, token):
    text = json.dumps(base()).replace('"density": 1', f'"density": {token}')
    assert token in text
    p = tmp_path / "s.json"
    p.write_text(text)
    with pytest.raises(SceneError) as ei:
        S.load(p)
    assert ei.value.path == "objects[0].material.density"
    assert token in ei.value.message and "non-finite" in ei.value.message


def test_nan_token_inside_vector_and_overflow(tmp_path):
    text = json.dumps(base()).replace('"radii": [1, 2, 3]', '"radii": [1, NaN, 3]')
    text = text.replace('"fov_y_deg": 40', '"fov_y_deg": 1e999')
    p = tmp_path / "s.json"
    p.write_text(text)
    with pytest.raises(SceneError) as ei:
        S.load(p)
    got = dict(ei.value.problems)
    assert "non-finite" in got["camera.fov_y_deg"]
    assert "must be 3 positive numbers" in got["objects[0].primitive.radii"]


def test_python_nan_in_dict_rejected():
    assert_problem(with_(lambda d: d["camera"].update(far=float("inf"))), "camera.far", "non-finite")
    assert_problem(with_(lambda d: obj0(d)["material"].update(edge=float("nan"))),
                   "objects[0].material.edge", "NaN")


def test_loading_never_evaluates_code(tmp_path):
    marker = tmp_path / "pwned"
    payload = f"__import__('os').system('touch {marker}')"
    d = with_(lambda d: obj0(d)["material"].update(density=payload))
    p = tmp_path / "s.json"
    p.write_text(json.dumps(d))
    with pytest.raises(SceneError) as ei:
        S.load(p)
    assert ei.value.path == "objects[0].material.density"
    assert "expected a number ≥ 0, got \"__import__" in ei.value.message
    assert not marker.exists()


# ---------------------------------------------------------------------------
# structure: unknown keys, required keys, top level

def test_unknown_key_message():
    d = with_(lambda d: obj0(d)["material"].update(densty=2))
    ps = dict(probs(d))
    msg = ps["objects[0].material.densty"]
    assert msg.startswith("unknown key (expected one of: albedo, density, edge, emission, ")
    assert 'did you mean "density"' in msg


def test_unknown_keys_everywhere():
    assert_problem(with_(lambda d: d.update(extra=1)), "extra", "unknown key")
    assert_problem(with_(lambda d: d["camera"].update(lens=50)), "camera.lens", "unknown key")
    assert_problem(with_(lambda d: obj0(d).update(colour=1)), "objects[0].colour", "unknown key")
    assert_problem(with_(lambda d: obj0(d)["primitive"].update(sheets=1)), "objects[0].primitive.sheets",
                   "unknown key")
    assert_problem(with_(lambda d: d.update(render={"spp": 4})), "render.spp", "unknown key")


def test_duplicate_keys_in_file(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(base())[:-1] + ', "version": 1}')
    with pytest.raises(SceneError) as ei:
        S.load(p)
    assert ("version", "duplicate key") in ei.value.problems


def test_top_level_rules():
    assert_problem(with_(lambda d: d.update(format="clouds")), "format", '"functional-clouds"')
    assert_problem(with_(lambda d: d.update(version=2)), "version", "unsupported version 2")
    assert_problem(with_(lambda d: d.pop("camera")), "camera", "required key is missing")
    assert_problem(with_(lambda d: d.pop("objects")), "objects", "required key is missing")
    assert_problem(with_(lambda d: d.update(objects={})), "objects", "expected a list")
    assert probs([1, 2]) == [("", "expected a JSON object at the top level, got [1, 2]")]
    assert_problem(with_(lambda d: d.update(background=[-1, 0, 0])), "background", "≥ 0")


def test_all_problems_are_collected():
    def ch(d):
        d["camera"]["width"] = "640"
        d["objects"].append({"primitive": {"type": "cylinder", "radii": [1, 1]},
                             "material": {"type": "volume", "density": -1}})
        d["objects"].append({"primitive": {"type": "ellipsoid", "radii": [1, 1, 1]},
                             "perturbations": [{"center": [0, 0, 0], "radii": [1, 0, 1], "amplitude": 1}],
                             "material": {"type": "volume", "density": 1}})
        d["lights"] = [{"type": "spot"}]
    d = with_(ch)
    with pytest.raises(SceneError) as ei:
        S.validate(d)
    e = ei.value
    paths = [p for p, _ in e.problems]
    assert (e.path, e.message) == e.problems[0]
    assert e.path == "camera.width"
    for want in ("camera.width", "objects[1].bounds", "objects[1].material.density",
                 "objects[2].perturbations[0].radii", "lights[0].type"):
        assert want in paths
    assert len(e.problems) == 5


def test_perturbation_radii_message_exact():
    def ch(d):
        d["objects"] = [copy.deepcopy(d["objects"][0]) for _ in range(3)]
        d["objects"][2]["perturbations"] = [{"center": [0, 0, 0], "radii": [1, -2], "amplitude": 1}]
    with pytest.raises(SceneError) as ei:
        S.validate(with_(ch))
    assert str(ei.value) == "objects[2].perturbations[0].radii: must be 3 positive numbers"


# ---------------------------------------------------------------------------
# objects and primitives

def test_object_fields():
    assert_problem(with_(lambda d: obj0(d).update(name=3)), "objects[0].name", "expected a string")
    assert_problem(with_(lambda d: obj0(d).pop("material")), "objects[0].material", "required")
    assert_problem(with_(lambda d: obj0(d).pop("primitive")), "objects[0].primitive", "required")
    assert_problem(with_(lambda d: obj0(d).update(matrix_world=[[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0],
                                                                [0, 0, 0, 1]])),
                   "objects[0].matrix_world", "invertible")
    assert_problem(with_(lambda d: obj0(d).update(matrix_world=[[1, 0, 0, 2e9], [0, 1, 0, 0], [0, 0, 1, 0],
                                                                [0, 0, 0, 1]])),
                   "objects[0].matrix_world", "absurd")
    n = S.validate(with_(lambda d: obj0(d).update(name="puff")))
    assert n["objects"][0]["name"] == "puff"


def test_primitive_type_errors():
    assert_problem(with_(lambda d: obj0(d).update(primitive={"type": "sphere"})),
                   "objects[0].primitive.type", "must be one of")
    assert_problem(with_(lambda d: obj0(d).update(primitive={"radii": [1, 1, 1]})),
                   "objects[0].primitive.type", "required")
    assert_problem(with_(lambda d: obj0(d).update(primitive=[1, 1, 1])), "objects[0].primitive", "expected")


@pytest.mark.parametrize("radii, phrase", [
    ([1, 2], "must be 3 positive numbers"),
    ([1, 0, 1], "must be 3 positive numbers"),
    ([1, -1, 1], "must be 3 positive numbers"),
    ([1, 1e10, 1], "absurd"),
    ([1, 1e-12, 1], "absurd"),
    ("big", "must be 3 positive numbers"),
])
def test_ellipsoid_radii(radii, phrase):
    assert_problem(with_(lambda d: obj0(d)["primitive"].update(radii=radii)), "objects[0].primitive.radii", phrase)


@pytest.mark.parametrize("where", ["primitive", "perturbation"])
def test_radii_of_one_quadric_within_a_factor_of_1e5(where):
    """Found by fuzzing: an ellipsoid 2 x 1.5 x 1e-6 (1/r^2 spread 4e12) read as unbounded
    and rendered NaN in every pixel; a bulge 1e-9 thin, NaN where rays met it.  Beyond 1e5 the
    scene is refused by field; at 1e5 it validates and renders finite."""
    def put(radii):
        def f(d):
            if where == "primitive":
                obj0(d)["primitive"] = {"type": "ellipsoid", "radii": radii}
            else:
                obj0(d)["perturbations"] = [{"center": [0, 0, 0], "radii": radii, "amplitude": -0.5}]
        return with_(f)
    path = "objects[0].primitive.radii" if where == "primitive" else "objects[0].perturbations[0].radii"
    for radii in ([2, 1.5, 1e-6], [2e8, 1.5, 1.0], [1e-9, 0.5, 0.5]):
        assert_problem(put(radii), path, "at most 100000 times the smallest")
    # the same for an object's matrix: a shear of 1e6 (found by fuzzing: a 6-pixel render took
    # 2 minutes, its steps sized for the thin direction along a million units of the long one)
    sheared = [[0.8, 0.0, 0.0, 0.0], [0.0, 0.8, -1e6, 0.0], [0.0, 0.0, 0.8, 0.0], [0, 0, 0, 1]]
    assert_problem(with_(lambda d: obj0(d).update(matrix_world=sheared)),
                   "objects[0].matrix_world", "at most 100000 times another's")
    # (a texture's stretch and a grid's size are not shapes: any spread)
    S.validate(with_(lambda d: obj0(d)["material"].update(
        texture={"type": "noise", "stretch": [1.0, 1.0, 1e-7]})))
    sc = S.validate(put([1.0, 1.0, 1e-5]))
    sc["camera"].update(width=12, height=8)
    img = fclouds.render_scene(sc).rgba
    assert np.all(np.isfinite(img)) and 0.0 <= img[..., 3].min() and img[..., 3].max() <= 1.0


@pytest.mark.parametrize("prim", [
    {"type": "cylinder", "radii": [1, 2]},
    {"type": "cone", "radii": [1, 2]},
    {"type": "paraboloid", "radii": [1, 2]},
    {"type": "hyperboloid", "radii": [1, 2, 3], "sheets": 1},
    {"type": "hyperboloid", "radii": [1, 2, 3], "sheets": 2},
    {"type": "plane", "normal": [0, 0, 1], "offset": 0.5},
    {"type": "general", "coefficients": {"xx": 1, "yy": 1, "zz": -1, "c": -1}},
    {"type": "general", "coefficients": {"xx": 1, "yy": 1, "c": -1}},
])
def test_unbounded_primitives_need_bounds(prim):
    d = with_(lambda d: obj0(d).update(primitive=prim))
    assert_problem(d, "objects[0].bounds", "unbounded")
    obj0(d)["bounds"] = {"min": [-1, -1, -1], "max": [1, 1, 1]}
    n = S.validate(d)
    assert n["objects"][0]["bounds"] == {"min": [-1.0, -1.0, -1.0], "max": [1.0, 1.0, 1.0]}


def test_general_positive_definite_is_bounded_and_coefficients_filled():
    d = with_(lambda d: obj0(d).update(primitive={"type": "general", "coefficients": {
        "xx": 1e-8, "yy": 2e-8, "zz": 1e-8, "xy": 1e-8, "c": -1}}))
    co = S.validate(d)["objects"][0]["primitive"]["coefficients"]
    assert list(co) == ["xx", "yy", "zz", "xy", "xz", "yz", "x", "y", "z", "c"]
    assert co["xz"] == 0.0 and co["xx"] == 1e-8 and all(type(v) is float for v in co.values())


def test_general_coefficient_rules():
    p = "objects[0].primitive.coefficients"
    gen = lambda co: with_(lambda d: obj0(d).update(primitive={"type": "general", "coefficients": co}))  # noqa: E731
    assert_problem(gen({}), p, "at least one coefficient must be non-zero")
    assert_problem(gen({"xx": 0, "c": 0}), p, "at least one coefficient must be non-zero")
    assert_problem(gen({"xx": 1e13, "yy": 1, "zz": 1}), p + ".xx", "absurd")
    assert_problem(gen({"xx": 1, "yy": 1, "zz": 1, "w": 1}), p + ".w", "unknown key")
    assert_problem(gen({"xx": "1"}), p + ".xx", "expected a finite number")
    assert_problem(gen([1, 2]), p, "expected an object of quadric coefficients")


def test_hyperboloid_sheets():
    p = "objects[0].primitive"
    h = lambda **kw: with_(lambda d: obj0(d).update(  # noqa: E731
        primitive={"type": "hyperboloid", "radii": [1, 1, 1], **kw}, bounds={"min": [-1] * 3, "max": [1] * 3}))
    assert_problem(h(), p + ".sheets", "required")
    assert_problem(h(sheets=3), p + ".sheets", "must be 1 or 2")
    assert_problem(h(sheets=1.0), p + ".sheets", "must be 1 or 2")
    assert S.validate(h(sheets=2))["objects"][0]["primitive"]["sheets"] == 2


def test_plane_rules():
    p = "objects[0].primitive"
    pl = lambda **kw: with_(lambda d: obj0(d).update(  # noqa: E731
        primitive={"type": "plane", **kw}, bounds={"min": [-1] * 3, "max": [1] * 3}))
    assert_problem(pl(normal=[0, 0, 0], offset=0), p + ".normal", "not all zero")
    assert_problem(pl(normal=[0, 0, 1]), p + ".offset", "required")
    assert_problem(pl(normal=[0, 0, 1], offset="up"), p + ".offset", "expected a finite number")


def test_cylinder_radii_count():
    d = with_(lambda d: obj0(d).update(primitive={"type": "cylinder", "radii": [1, 1, 1]},
                                       bounds={"min": [-1] * 3, "max": [1] * 3}))
    assert_problem(d, "objects[0].primitive.radii", "must be 2 positive numbers")


def test_bounds_rules():
    p = "objects[0].bounds"
    assert_problem(with_(lambda d: obj0(d).update(bounds={"min": [0, 0, 0], "max": [1, 0, 1]})), p,
                   "min must be less than max")
    assert_problem(with_(lambda d: obj0(d).update(bounds={"min": [0, 0, 0]})), p + ".max", "required")
    assert_problem(with_(lambda d: obj0(d).update(bounds=[0, 1])), p, "expected an object")
    assert_problem(with_(lambda d: obj0(d).update(bounds={"min": [0, 0, -2e9], "max": [1, 1, 1]})),
                   p + ".min", "absurd")
    assert S.validate(with_(lambda d: obj0(d).update(bounds=None)))["objects"][0]["bounds"] is None


def test_perturbation_rules():
    p = "objects[0].perturbations"
    pt = lambda *ps: with_(lambda d: obj0(d).update(perturbations=list(ps)))  # noqa: E731
    assert_problem(pt({"center": [0, 0, 0], "radii": [1, 1, 1]}), p + "[0].amplitude", "required")
    assert_problem(pt({"center": [0, 0, 0], "radii": [1, 1, 1], "amplitude": 2e9}), p + "[0].amplitude", "absurd")
    assert_problem(pt({"center": [0, 0], "radii": [1, 1, 1], "amplitude": 1}), p + "[0].center", "must be 3 numbers")
    assert_problem(pt({"center": [0, 0, 0], "amplitude": 1}), p + "[0].radii", "required")
    assert_problem(pt({"center": [0, 0, 0], "radii": [1, 1, 1], "quadric": {"xx": 1}, "amplitude": 1}),
                   p + "[0]", "not both")
    assert_problem(pt({"quadric": {}, "amplitude": 1}), p + "[0].quadric", "non-zero")
    assert_problem(with_(lambda d: obj0(d).update(perturbations={})), p, "expected a list")
    ok = {"center": [0.5, 0, 0], "radii": [1, 1, 1], "amplitude": -1}
    q = {"quadric": {"xx": -1, "yy": -1, "zz": -1, "c": 1}, "amplitude": -0.5}
    n = S.validate(pt(ok, q))
    ps = n["objects"][0]["perturbations"]
    assert ps[0] == {"center": [0.5, 0.0, 0.0], "radii": [1.0, 1.0, 1.0], "amplitude": -1.0}
    assert set(ps[1]) == {"quadric", "amplitude"} and len(ps[1]["quadric"]) == 10


def test_negative_unbounded_quadric_perturbation_needs_bounds():
    d = with_(lambda d: obj0(d).update(perturbations=[{"quadric": {"x": 1}, "amplitude": -1}]))
    assert_problem(d, "objects[0].bounds", "perturbations[0] has a negative amplitude")
    obj0(d)["perturbations"][0]["amplitude"] = 1          # carving is fine
    S.validate(d)


# ---------------------------------------------------------------------------
# materials

def test_material_type_and_density():
    p = "objects[0].material"
    assert_problem(with_(lambda d: obj0(d).update(material={"type": "glass"})), p + ".type", "must be one of")
    assert_problem(with_(lambda d: obj0(d).update(material={"density": 1})), p + ".type", "required")
    assert_problem(with_(lambda d: obj0(d)["material"].pop("density")), p + ".density", "required")
    assert_problem(with_(lambda d: obj0(d)["material"].update(density=-1)), p + ".density", "≥ 0")
    assert_problem(with_(lambda d: obj0(d)["material"].update(density=1e7)), p + ".density", "absurd")
    assert S.validate(with_(lambda d: obj0(d)["material"].update(density=0)))


def test_volume_fields():
    p = "objects[0].material"
    m = lambda **kw: with_(lambda d: obj0(d)["material"].update(**kw))  # noqa: E731
    assert_problem(m(edge=-0.1), p + ".edge", "≥ 0")
    assert_problem(m(albedo=[1.2, 1, 1]), p + ".albedo", "must be 3 numbers in [0, 1]")
    assert_problem(m(emission=[0, -1, 0]), p + ".emission", "≥ 0")
    assert_problem(m(texture_mode="multiply"), p + ".texture_mode", "must be one of")
    assert_problem(m(phase_g=1.0), p + ".phase_g", "(-1, 1)")
    assert_problem(m(phase_g2=-1), p + ".phase_g2", "(-1, 1)")
    assert_problem(m(phase_blend=1.5), p + ".phase_blend", "[0, 1]")
    assert_problem(m(texture=5), p + ".texture", "expected a texture object or null")
    n = S.validate(m(edge=0.25, albedo=[0.9, 0.8, 0.7], emission=[1, 2, 3], phase_g=0.5, phase_g2=-0.3,
                     phase_blend=0.25, texture_mode="inverse"))
    mat = n["objects"][0]["material"]
    assert mat["edge"] == 0.25 and mat["phase_g2"] == -0.3 and mat["texture_mode"] == "inverse"


def test_ramps():
    p = "objects[0].material.albedo"
    ramp = {"ramp": [[0, [0.5, 0.5, 0.5]], [0.5, [1, 1, 1]], [0.5, [0, 0, 0]], [1, [1, 0, 1]]]}
    n = S.validate(with_(lambda d: obj0(d)["material"].update(albedo=ramp)))
    assert n["objects"][0]["material"]["albedo"] == {"ramp": [[0.0, [0.5, 0.5, 0.5]], [0.5, [1.0, 1.0, 1.0]],
                                                              [0.5, [0.0, 0.0, 0.0]], [1.0, [1.0, 0.0, 1.0]]]}
    m = lambda a: with_(lambda d: obj0(d)["material"].update(albedo=a))  # noqa: E731
    assert_problem(m({"ramp": []}), p + ".ramp", "non-empty list")
    assert_problem(m({"ramp": [[0.6, [1, 1, 1]], [0.2, [1, 1, 1]]]}), p + ".ramp[1][0]", "non-decreasing")
    assert_problem(m({"ramp": [[1.5, [1, 1, 1]]]}), p + ".ramp[0][0]", "[0, 1]")
    assert_problem(m({"ramp": [[0, [2, 1, 1]]]}), p + ".ramp[0][1]", "[0, 1]")
    assert_problem(m({"ramp": [[0, [1, 1, 1], 3]]}), p + ".ramp[0]", "expected a stop")
    assert_problem(m({"ramp": [[0, [1, 1, 1]]], "mode": "linear"}), p + ".mode", "unknown key")
    # surface colour ramps allow colours > 1
    d = with_(lambda d: obj0(d).update(material={"type": "surface", "color": {"ramp": [[0, [2, 2, 2]]]}}))
    assert S.validate(d)["objects"][0]["material"]["color"] == {"ramp": [[0.0, [2.0, 2.0, 2.0]]]}


def test_surface_material():
    p = "objects[0].material"
    s = lambda **kw: with_(lambda d: obj0(d).update(material={"type": "surface", **kw}))  # noqa: E731
    n = S.validate(s())
    assert n["objects"][0]["material"] == {"type": "surface", "color": [1.0, 1.0, 1.0], "shading": "flat",
                                           "ambient": 0.1, "diffuse": 0.8, "specular": 0.2, "shininess": 32.0}
    assert S.validate(s(shading="phong", ambient=0, shininess=4))["objects"][0]["material"]["shininess"] == 4.0
    assert_problem(s(shading="gouraud"), p + ".shading", "must be one of")
    assert_problem(s(shininess=0), p + ".shininess", "> 0")
    assert_problem(s(diffuse=-1), p + ".diffuse", "≥ 0")
    assert_problem(s(color=[-1, 0, 0]), p + ".color", "≥ 0")
    assert_problem(s(density=1), p + ".density", "unknown key")


# ---------------------------------------------------------------------------
# textures

def tex(t):
    return with_(lambda d: obj0(d)["material"].update(texture=t))


def test_noise_texture_defaults_and_rules():
    n = S.validate(tex({"type": "noise"}))
    assert n["objects"][0]["material"]["texture"] == {
        "type": "noise", "seed": 0, "frequency": 1.0, "octaves": 4, "gain": 0.5, "lacunarity": 2.0,
        "offset": [0.0, 0.0, 0.0], "stretch": [1.0, 1.0, 1.0], "resolution": 64}
    p = "objects[0].material.texture"
    assert_problem(tex({"type": "noise", "stretch": [1, 0, 1]}), p + ".stretch", "positive")
    assert_problem(tex({"type": "noise", "stretch": [1, 1]}), p + ".stretch", "3 positive numbers")
    assert_problem(tex({"type": "noise", "octaves": 13}), p + ".octaves", "1..12")
    assert_problem(tex({"type": "noise", "octaves": 2.5}), p + ".octaves", "expected an integer")
    assert_problem(tex({"type": "noise", "resolution": 4}), p + ".resolution", "8..512")
    assert_problem(tex({"type": "noise", "frequency": 0}), p + ".frequency", "> 0")
    assert_problem(tex({"type": "noise", "gain": 1.5}), p + ".gain", "[0, 1]")
    assert_problem(tex({"type": "noise", "lacunarity": 0.5}), p + ".lacunarity", "≥ 1")
    assert_problem(tex({"type": "noise", "seed": -1}), p + ".seed", "≥ 0")
    assert_problem(tex({"type": "noise", "offset": [0, 0]}), p + ".offset", "must be 3 numbers")
    assert_problem(tex({"type": "noise", "file": "x.npy"}), p + ".file", "unknown key")
    assert_problem(tex({"type": "perlin"}), p + ".type", "must be one of")


def test_grid_texture_path_rules():
    p = "objects[0].material.texture"
    g = lambda f: tex({"type": "grid", "file": f, "size": [1, 1, 1]})  # noqa: E731
    assert_problem(g("/abs/grid.npy"), p + ".file", "absolute path")
    assert_problem(g("C:\\grids\\a.npy"), p + ".file", "absolute path")
    assert_problem(g("grid.npz"), p + ".file", ".npy")
    assert_problem(tex({"type": "grid", "file": "a.npy"}), p + ".size", "required")
    assert_problem(tex({"type": "grid", "file": "a.npy", "size": [1, 0, 1]}), p + ".size", "3 positive numbers")
    assert_problem(tex({"type": "grid", "file": "a.npy", "size": [1, 1, 1], "wrap": "mirror"}), p + ".wrap",
                   "must be one of")
    # without base_dir the file is not checked
    n = S.validate(g("../shared/grid.npy"))
    assert n["objects"][0]["material"]["texture"] == {"type": "grid", "file": "../shared/grid.npy",
                                                      "size": [1.0, 1.0, 1.0], "wrap": "repeat"}


def test_grid_texture_file_checks(tmp_path):
    p = "objects[0].material.texture.file"
    g = lambda f: tex({"type": "grid", "file": f, "size": [1, 1, 1]})  # noqa: E731
    (tmp_path / "sub").mkdir()
    np.save(tmp_path / "sub" / "ok.npy", np.random.default_rng(0).random((4, 5, 6)).astype(np.float32))
    np.save(tmp_path / "flat.npy", np.zeros((4, 4)))
    np.save(tmp_path / "hot.npy", np.full((3, 3, 3), 1.5))
    nan = np.zeros((3, 3, 3)); nan[1, 1, 1] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    np.save(tmp_path / "thin.npy", np.zeros((1, 4, 4)))
    np.save(tmp_path / "obj.npy", np.array([[[{"a": 1}]]], dtype=object), allow_pickle=True)
    np.save(tmp_path / "cplx.npy", np.zeros((2, 2, 2), dtype=complex))
    S.validate(g("sub/ok.npy"), base_dir=tmp_path)
    S.validate(g("../" + tmp_path.name + "/sub/ok.npy"), base_dir=tmp_path)
    assert_problem(g("missing.npy"), p, "file not found", base_dir=tmp_path)
    assert_problem(g("flat.npy"), p, "3-D", base_dir=tmp_path)
    assert_problem(g("hot.npy"), p, "[0, 1]", base_dir=tmp_path)
    assert_problem(g("nan.npy"), p, "finite", base_dir=tmp_path)
    assert_problem(g("thin.npy"), p, "2..1024", base_dir=tmp_path)
    assert_problem(g("obj.npy"), p, "allow_pickle=False", base_dir=tmp_path)
    assert_problem(g("cplx.npy"), p, "real numbers", base_dir=tmp_path)


def test_load_resolves_grid_next_to_scene(tmp_path):
    np.save(tmp_path / "g.npy", np.full((2, 2, 2), 0.5))
    d = tex({"type": "grid", "file": "g.npy", "size": [2, 2, 2], "wrap": "clamp"})
    S.dump(d, tmp_path / "scene.json")
    n = S.load(tmp_path / "scene.json")
    assert n["objects"][0]["material"]["texture"]["wrap"] == "clamp"
    (tmp_path / "g.npy").unlink()
    with pytest.raises(SceneError) as ei:
        S.load(tmp_path / "scene.json")
    assert ei.value.path == "objects[0].material.texture.file"


# ---------------------------------------------------------------------------
# lights, atmosphere, render

def test_lights():
    lights = [{"type": "ambient", "color": [0.1, 0.2, 0.3]},
              {"type": "sun", "direction": [0, 0, -1]},
              {"type": "point", "position": [1, 2, 3]}]
    n = S.validate(with_(lambda d: d.update(lights=lights)))
    assert n["lights"] == [
        {"type": "ambient", "color": [0.1, 0.2, 0.3], "occlusion": False},
        {"type": "sun", "direction": [0.0, 0.0, -1.0], "color": [1.0, 1.0, 1.0], "irradiance": 1.0, "angle": 0.0},
        {"type": "point", "position": [1.0, 2.0, 3.0], "color": [1.0, 1.0, 1.0], "power": 1000.0, "radius": 0.0}]
    L = lambda *ls: with_(lambda d: d.update(lights=list(ls)))  # noqa: E731
    assert_problem(L({"type": "spot"}), "lights[0].type", 'must be one of: "ambient", "sun", "point"')
    assert_problem(L({"type": "ambient"}), "lights[0].color", "required")
    assert_problem(L({"type": "ambient", "color": [1, 1, 1], "occlusion": "yes"}), "lights[0].occlusion",
                   "expected true or false")
    assert_problem(L({"type": "sun", "direction": [0, 0, 0]}), "lights[0].direction", "not all zero")
    assert_problem(L({"type": "sun", "direction": [0, 0, -1], "angle": math.pi}), "lights[0].angle", "[0, ")
    assert_problem(L({"type": "sun", "direction": [0, 0, -1], "irradiance": -1}), "lights[0].irradiance", "≥ 0")
    assert_problem(L({"type": "point", "position": [0, 0, 0], "power": -5}), "lights[0].power", "≥ 0")
    assert_problem(L({"type": "point", "position": [0, 0, 0], "radius": -1}), "lights[0].radius", "≥ 0")
    assert_problem(L({"type": "point"}), "lights[0].position", "required")
    assert_problem(L({"type": "point", "position": [0, 0, 0], "direction": [0, 0, 1]}), "lights[0].direction",
                   "unknown key")
    assert_problem(with_(lambda d: d.update(lights={"type": "sun"})), "lights", "expected a list")


def test_atmosphere():
    A = lambda a: with_(lambda d: d.update(atmosphere=a))  # noqa: E731
    n = S.validate(A({"fog": {"type": "linear", "color": [1, 1, 1]}}))
    assert n["atmosphere"] == {"fog": {"type": "linear", "color": [1.0, 1.0, 1.0], "start": 0.0, "end": 100.0,
                                       "density": 0.01}, "layers": None}
    assert S.validate(A({"fog": {"type": "exp2", "color": [1, 1, 1], "start": 5, "end": 5}}))
    assert S.validate(A(None))["atmosphere"] is None
    assert S.validate(A({}))["atmosphere"] == {"fog": None, "layers": None}
    assert_problem(A({"fog": {"type": "fancy", "color": [1, 1, 1]}}), "atmosphere.fog.type", "must be one of")
    assert_problem(A({"fog": {"type": "exp"}}), "atmosphere.fog.color", "required")
    assert_problem(A({"fog": {"type": "linear", "color": [1, 1, 1], "start": 10, "end": 5}}),
                   "atmosphere.fog.end", "≥ start")
    assert_problem(A({"fog": {"type": "exp", "color": [1, 1, 1], "density": -1}}), "atmosphere.fog.density", "≥ 0")
    lay = lambda *alts: [{"altitude": a, "color": [1, 1, 1], "attenuation": 0.1} for a in alts]  # noqa: E731
    n = S.validate(A({"layers": lay(0, 100, 100, 200)}))
    assert [x["altitude"] for x in n["atmosphere"]["layers"]] == [0.0, 100.0, 100.0, 200.0]
    assert_problem(A({"layers": lay(0)}), "atmosphere.layers", "at least 2")
    assert_problem(A({"layers": lay(0, 100, 50)}), "atmosphere.layers[2].altitude", "non-decreasing")
    assert_problem(A({"layers": [{"altitude": 0, "color": [1, 1, 1]}] + lay(1)}),
                   "atmosphere.layers[0].attenuation", "required")
    assert_problem(A({"haze": 1}), "atmosphere.haze", "unknown key")
    assert_problem(A([1]), "atmosphere", "expected an object or null")


def test_render_settings():
    R = lambda **kw: with_(lambda d: d.update(render=kw))  # noqa: E731
    n = S.validate(R(samples_per_pixel=16, max_step=0.5, jitter=False, seed=3, leaf_tile=32, threads=4,
                     tolerance=1e-6, transmittance_epsilon=0, parallel="processes",
                     adaptive_pixels=False))
    assert n["render"] == {"samples_per_pixel": 16, "transmittance_epsilon": 0.0, "tolerance": 1e-6,
                           "max_step": 0.5, "jitter": False, "seed": 3, "leaf_tile": 32, "threads": 4,
                           "parallel": "processes", "adaptive_pixels": False,
                           "multiple_scattering": None}
    assert_problem(R(samples_per_pixel=0), "render.samples_per_pixel", "1..4096")
    assert_problem(R(samples_per_pixel=5000), "render.samples_per_pixel", "1..4096")
    assert_problem(R(transmittance_epsilon=0.6), "render.transmittance_epsilon", "[0, 0.5]")
    assert_problem(R(tolerance=0), "render.tolerance", "[1e-6, 0.5]")
    assert_problem(R(max_step=0), "render.max_step", "> 0")
    assert_problem(R(max_step=5e-324), "render.max_step", "at least 1e-9")
    assert_problem(R(jitter="yes"), "render.jitter", "expected true or false")
    assert_problem(R(adaptive_pixels=1), "render.adaptive_pixels", "expected true or false")
    assert_problem(R(seed=1.5), "render.seed", "expected an integer")
    assert_problem(R(leaf_tile=3), "render.leaf_tile", 'must be "auto" or one of 1, 2, 4, 8, 16, 32')
    assert_problem(R(leaf_tile="big"), "render.leaf_tile", 'must be "auto" or one of')
    assert_problem(R(threads=-1), "render.threads", "≥ 0")
    assert_problem(R(parallel="fast"), "render.parallel", "auto")
    assert_problem(with_(lambda d: d.update(render=[])), "render", "expected an object")


# ---------------------------------------------------------------------------
# load / dump

def test_round_trip_dump_load(tmp_path):
    (tmp_path / "textures").mkdir()
    np.save(tmp_path / "textures" / "wisps.npy", np.full((8, 8, 16), 0.25))
    for d in (base(), full_doc_example()):
        n = S.validate(d)
        p = tmp_path / "rt.json"
        S.dump(n, p)
        assert S.load(p) == n
        assert S.validate(json.loads(S.dumps(n))) == n
        assert S.validate(S.validate(d)) == n


def test_dump_is_atomic(tmp_path, monkeypatch):
    p = tmp_path / "scene.json"
    S.dump(S.validate(base()), p)
    before = p.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("serialization failed")
    monkeypatch.setattr(json, "dumps", boom)
    with pytest.raises(RuntimeError):
        S.dump(S.validate(base()), p)
    monkeypatch.undo()
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["scene.json"]


def test_dump_failure_while_writing_leaves_old_file(tmp_path, monkeypatch):
    p = tmp_path / "scene.json"
    p.write_text("old")

    def bad_fsync(fd):
        raise OSError("disk on fire")
    monkeypatch.setattr(os, "fsync", bad_fsync)
    with pytest.raises(OSError):
        S.dump(S.validate(base()), p)
    monkeypatch.undo()
    assert p.read_text() == "old"
    assert os.listdir(tmp_path) == ["scene.json"]


def test_dumps_refuses_nan_and_is_indented():
    text = S.dumps(S.validate(base()))
    assert text.startswith("{\n  \"format\"")
    with pytest.raises(ValueError):
        S.dumps({"x": float("nan")})


def test_malformed_json_reports_line_and_column(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text('{\n  "format": "functional-clouds",\n  "version": 1,,\n}')
    with pytest.raises(SceneError) as ei:
        S.load(p)
    assert ei.value.path in ("", "(file)")
    assert "line 3" in ei.value.message and "column" in ei.value.message
    assert str(p) in ei.value.message


def test_missing_file_names_the_file(tmp_path):
    p = tmp_path / "nope.json"
    with pytest.raises(SceneError) as ei:
        S.load(p)
    assert "nope.json" in str(ei.value)


def test_scene_error_is_value_error():
    with pytest.raises(ValueError):
        S.validate({})


# ---------------------------------------------------------------------------
# documentation examples and JSON Schema

def doc_examples():
    text = DOC.read_text(encoding="utf-8")
    blocks = re.findall(r"```json\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    return [json.loads(b) for b in blocks]


def full_doc_example():
    return [e for e in doc_examples() if len(e.get("objects", [])) > 1][0]


def test_doc_examples_are_valid():
    for ex in doc_examples():
        assert S.problems(ex) == []
        S.validate(ex)


def test_schema_file_is_json_with_closed_objects():
    schema = json.loads(SCHEMA.read_text())
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "object":
                assert node.get("additionalProperties") is False, node
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(schema)


def test_schema_accepts_examples_and_normalized_and_rejects_bad():
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    v = jsonschema.Draft202012Validator(schema)
    scenes = doc_examples() + [base()]
    scenes.append(with_(lambda d: d["objects"].append(
        {"primitive": {"type": "general", "coefficients": {"xx": 1, "yy": 1, "c": -1}},
         "bounds": {"min": [-1] * 3, "max": [1] * 3},
         "material": {"type": "surface"}})))
    for sc in scenes:
        for doc in (sc, S.validate(sc)):
            errs = [e.message for e in v.iter_errors(doc)]
            assert errs == [], errs
    for bad in (with_(lambda d: obj0(d)["material"].update(densty=1)),
                with_(lambda d: d["camera"].update(width=True)),
                with_(lambda d: d["camera"].update(matrix_world=S._identity())),
                with_(lambda d: obj0(d)["primitive"].update(radii=[1, -1, 1]))):
        assert not v.is_valid(bad)


def test_huge_json_integers_do_not_crash(tmp_path):
    big = "1" + "0" * 400
    text = json.dumps(base()).replace('"fov_y_deg": 40', f'"fov_y_deg": {big}')
    text = text.replace('"position": [0, -10, 0]', f'"position": [0, -10, {big}]')
    p = tmp_path / "s.json"
    p.write_text(text)
    with pytest.raises(SceneError) as ei:
        S.load(p)
    got = dict(ei.value.problems)
    assert "too large" in got["camera.fov_y_deg"]
    assert got["camera.position"].startswith("must be 3 numbers")
