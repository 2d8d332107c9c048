"""Artist experience (issue 6) in Blender: generators, regenerate, presets, wind, keyframed
growth, frame-range export and an animation render (subprocess scenario 'artist')."""
import pytest


_CACHE = {}


@pytest.fixture
def artist(scenario, bpy_python):
    # one scenario run per interpreter serves every test of this module
    if bpy_python not in _CACHE:
        _CACHE[bpy_python] = scenario("artist", "all", timeout=600)
    return _CACHE[bpy_python]


def test_generators_build_export_and_render(artist):
    gens = artist["generators"]
    assert set(gens) >= {"CUMULUS_HUMILIS", "CUMULUS_MEDIOCRIS", "CUMULUS_CONGESTUS",
                         "STRATUS", "CIRRUS", "FOG_BANK", "SMOKE_PUFF", "CLASSIC"}
    for kind, g in gens.items():
        assert g["result"] == ["FINISHED"], kind
        assert g["stored"] == kind and g["seed"] == 3, kind
        assert g["n_kids"] == g["n_spec"] == g["n_export"] > 0, kind
        assert g["pert_err"] < 1e-4, kind
        if g["spec_bounds"]:
            assert g["bounds"]["min"] == pytest.approx(g["spec_bounds"]["min"], abs=1e-5)
        if g["spec_density"] is not None:
            assert g["density"] == pytest.approx(g["spec_density"], rel=1e-5)
        assert g["finite"] and g["shape"] == [36, 64, 4], kind
        assert g["alpha_max"] > 0.3, (kind, g["alpha_max"])
    assert gens["FOG_BANK"]["layers"] and gens["FOG_BANK"]["atmosphere"]
    assert gens["SMOKE_PUFF"]["layers"] is None


def test_regenerate_in_place(artist):
    r = artist["regen"]
    assert r["result"] == ["FINISHED"]
    assert r["differs"] and r["same_again"] and r["same_count"]
    assert r["scaled"] == pytest.approx(2.0, rel=1e-4)
    assert r["kind_switch"][:3] == [["FINISHED"], "SMOKE_PUFF", 5]
    assert r["objects"] == r["kind_switch"][3] or r["objects"] >= r["kind_switch"][3]
    assert {"seed", "scale", "kind"} <= set(r["props"])


def test_presets(artist):
    p = artist["presets"]
    assert p["menus"] == [True, True]
    assert "Storm_Grey.py" in p["look_files"] and "Final.py" in p["quality_files"]
    assert "Storm_Grey.py" in p["found"]
    assert p["apply"] == ["FINISHED"]
    assert p["look"]["density"] == pytest.approx(12.0)
    assert p["look"]["albedo"] == pytest.approx([0.6, 0.62, 0.66], abs=1e-6)
    assert p["look"]["noise_octaves"] == 6
    assert p["apply_q"] == ["FINISHED"]
    assert p["quality"]["tolerance"] == pytest.approx(0.005)
    assert p["quality"]["samples"] == 4 and p["quality"]["leaf_tile"] == "AUTO"
    assert p["quality"]["leaf_tile_stored"] == ["16", "32", "1", "AUTO"]
    assert p["quality"]["preset"] == "CUSTOM"
    assert p["add"] == ["FINISHED"] and p["mine_exists"]
    assert p["mine_density"] == pytest.approx(7.25) and p["mine_mode"] == "INVERSE"
    assert p["add_q"] == ["FINISHED"] and p["mine_tol"] == pytest.approx(0.0123)


def test_wind_moves_texture_and_drifts_perturbations(artist):
    w = artist["wind"]
    off = w["offsets"]
    # wind 2.4 m/s at 24 fps: 0.1 m per frame; texture offset = offset0 - wind·t
    for f in range(3):
        t = (f + 1) / 24.0
        assert off[f] == pytest.approx([0.1 - 2.4 * t, 0.2, 0.3], abs=1e-6)
    c = w["centers"]
    assert c[1][0] - c[0][0] == pytest.approx(0.5 * 0.1, abs=1e-5)   # drift 0.5
    assert c[2][0] - c[1][0] == pytest.approx(0.05, abs=1e-5)
    assert c[1][1:] == pytest.approx(c[0][1:], abs=1e-6)


def test_keyframed_growth(artist):
    a = artist["wind"]["amps"]
    assert a[0] == pytest.approx(-0.5) and a[2] == pytest.approx(-2.0)
    assert -2.0 < a[1] < -0.5


def test_export_frame_range(artist):
    e = artist["export_range"]
    assert e["result"] == ["FINISHED"]
    assert e["files"] == ["scene_0001.json", "scene_0002.json", "scene_0003.json"]
    assert e["amps"][0] == pytest.approx(-0.5) and e["amps"][2] == pytest.approx(-2.0)
    assert e["frame_after"] == 2
    assert e["suffix"] == ["one_0002.json"]


def test_animation_render_writes_each_frame(artist):
    r = artist["render_anim"]
    assert r["result"] == ["FINISHED"]
    assert r["files"] == ["frame_0001.png", "frame_0002.png"]
    assert r["differ"] > 0.0          # the cloud moved/grew between the frames
