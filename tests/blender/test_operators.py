"""Operators, save/load round trip of properties, undo, bad values (subprocess scenario)."""
import pytest


@pytest.fixture
def ops_result(scenario):
    return scenario("operators")


def test_operators(ops_result):
    r = ops_result
    assert r["add_cloud"] == ["FINISHED"]
    assert r["children"] == 12 and r["proxy_faces"] > 100
    assert r["visible_camera"] is False     # proxy invisible to Cycles/EEVEE rays
    for p, v in r["primitives"].items():
        assert v["result"] == ["FINISHED"] and v["primitive"] == p and v["faces"] > 0, p
        assert v["use_bounds"] == (p != "ELLIPSOID"), p
    assert r["add_pert"] == r["select_pert"] == r["remove_pert"] == ["FINISHED"]
    assert r["selected_is_child"]
    assert r["child_counts"] == [12, 13, 12]
    assert r["update_proxy"] == ["FINISHED"]
    assert r["proxy_rebuilt_by_handler"]
    assert r["export"] == ["FINISHED"] and r["exported_objects"] == 1
    assert r["exported_perts"] == 12
    assert r["import"] == ["FINISHED"] and r["imported_clouds"] == 1
    assert r["imported_perts"] == 12
    assert r["setup_compositing"] == ["FINISHED"] and r["base_engine"] == "CYCLES"
    assert r["base_camera"]


def test_save_load_round_trip(ops_result):
    r = ops_result
    for k, v in r["saved"].items():
        got = r["loaded"][k]
        if isinstance(v, float):
            assert got == pytest.approx(v, rel=1e-6), k
        elif isinstance(v, list) and v and isinstance(v[0], float):
            assert got == pytest.approx(v, rel=1e-6), k
        else:
            assert got == v, k
    s = r["scene_loaded"]
    assert s["preset"] == "FINAL" and s["samples"] == 4 and s["tolerance"] == pytest.approx(0.005)
    assert s["fog"] and s["fog_type"] == "LINEAR" and s["layers"] == 2
    assert r["animated"]                    # properties are keyframable and saved
    assert r["kid_amp"] == pytest.approx(-2.5)


def test_undo_in_background(ops_result):
    """Undo (with the background window in the context) takes back a property edit and the
    whole add-cloud operator."""
    u = ops_result["undo"]
    assert "error" not in u, u
    assert u["add"] == ["FINISHED"] and u["after"] > u["before"]
    assert u["density_undone"] == pytest.approx(7.5)
    assert u["undone"] == u["before"]


def test_bad_values_clear_reports(ops_result):
    r = ops_result
    assert r["zero_radii"] == ["Cloud 'BadCloud': fclouds.radii[1] is 0 "
                               "(radii must be finite and > 0)"]
    assert r["nan_driver_value"] == "0.0"        # Blender turns a NaN driver result into 0
    assert r["nan_driver"] == ["Cloud 'BadCloud': fclouds.radii[2] is 0 "
                               "(radii must be finite and > 0)"]
    assert r["nan_value"] == "nan"
    assert len(r["nan"]) == 1 and "NanBump" in r["nan"][0] and "BadCloud" in r["nan"][0]
    assert "perturbation_amplitude" in r["nan"][0]
    assert len(r["flat"]) == 1 and r["flat"][0].startswith("Cloud 'BadCloud': perturbation 'FlatBump'")
    assert "at most 100000 times" in r["flat"][0]
    assert "BadCloud" in r["render_bad"] and "radii[1]" in r["render_bad"]
    assert "Traceback" not in r["_stdout"]
    assert not r["bad_png_written"]
