"""Rendering through the FUNCTIONAL_CLOUDS engine (subprocess scenario)."""
import pytest


@pytest.fixture
def render_result(scenario):
    return scenario("render")


def test_passes_match_standalone_render(render_result):
    r = render_result
    assert r["result_passes"] == ["Combined", "Depth", "CloudTransmittance"]
    assert {"ViewLayer.Combined.R", "ViewLayer.Combined.A"} <= set(r["channels"])
    if r["passes_from_exr"]:
        assert {"ViewLayer.Depth.Z", "ViewLayer.CloudTransmittance.X"} <= set(r["channels"])
    assert r["shape"] == [32, 48, 4]
    assert r["alpha_max"] > 0.5 and r["alpha_min"] == 0.0     # a cloud on an empty film
    tol = r["tolerance"]
    assert r["leaf_tile"] == "auto"                         # the panel's default, exported as such
    # the engine renders the very dict the exporter writes: per-pixel agreement
    assert r["rgba_max_diff"] <= tol
    assert r["trans_max_diff"] <= tol
    assert r["depth_max_diff"] <= 1e-3
    assert r["depth_empty_ok"]
    assert r["trans_alpha"] < 1e-5                          # T = 1 - alpha (film transparent)
    assert r["row_coverage_engine"] == pytest.approx(r["row_coverage_render"], abs=0.05)


def test_stats_line_says_when_a_dim_image_went_finer(render_result):
    """With the world black (no sky light, a transparent film over black) the cloud is a dim
    image (brightness.py): the renderer holds the tolerance by rendering at a finer one, and
    what the engine adds to Blender's stats line after the render says so, with both
    tolerances; over the scene's own sky-lit world it renders at its tolerance and adds
    nothing."""
    r = render_result
    assert r["tolerance_used"] == r["tolerance"] and r["stats_note"] == ""
    assert r["dim_background"] == [0.0, 0.0, 0.0]
    assert r["dim_tolerance_used"] < r["dim_tolerance"] == r["tolerance"]
    assert r["dim_note"] == (f" | dim image: tolerance {r['dim_tolerance']:g} held at "
                             f"{r['dim_tolerance_used']:.3g}")


def test_resolution_percentage_and_border(render_result):
    r = render_result
    assert r["half_shape"] == [16, 24]
    assert r["crop_shape"] == [16, 24] and r["crop_diff"] < 0.05
    assert r["border_shape"] == [32, 48]
    assert r["border_inside_diff"] < 0.05 and r["border_outside_max"] == 0.0


def test_cancel(render_result):
    assert render_result["cancel"] == "RenderCancelled"
    assert render_result["cancel_seconds"] < 1.0


def test_an_engine_freed_by_blender_is_collected_quietly(render_result):
    """Found by fuzzing the properties: after edits, Blender sometimes frees an engine's RNA
    before Python collects the engine, and its __del__ printed a ReferenceError traceback on
    the console."""
    assert render_result["del_freed"] == "quiet"


def test_export_import_export_identical(render_result):
    r = render_result
    assert r["d1_quadric_perts"] >= 1          # a rotated perturbation exports as a quadric
    assert r["roundtrip_identical"], r.get("roundtrip_diff_keys")
