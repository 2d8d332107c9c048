"""The command line as a pipeline uses it: exit codes, one-line errors, files written."""

import json
import subprocess
import sys

import numpy as np

from fclouds import image_io

from reference import look_at

FCLOUDS = [sys.executable, "-m", "fclouds.cli"]


def run(*args, cwd=None, env=None):
    return subprocess.run(FCLOUDS + [str(a) for a in args], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env=env)


def small_scene(path, **over):
    data = {"format": "functional-clouds", "version": 1,
            "camera": {"type": "perspective", "fov_y_deg": 40.0,
                       "matrix_world": look_at((0, -8, 1), (0, 0, 0)),
                       "width": 32, "height": 24},
            "objects": [{"name": "e", "primitive": {"type": "ellipsoid", "radii": [2, 1.5, 1]},
                         "material": {"type": "volume", "density": 2.0}}],
            "background": [0.2, 0.3, 0.4],
            "lights": [{"type": "ambient", "color": [1, 1, 1]}]}
    data.update(over)
    path.write_text(json.dumps(data))
    return path


def test_render_writes_exr_with_rgbaz_and_png(tmp_path):
    scene = small_scene(tmp_path / "s.json")
    r = run("render", scene, "-o", tmp_path / "out" / "a.exr", "--width", 40, "--height", 20)
    assert r.returncode == 0, r.stderr
    ch = image_io.read_exr(tmp_path / "out" / "a.exr")
    assert set(ch) == {"R", "G", "B", "A", "Z"}
    assert ch["A"].shape == (20, 40)
    assert ch["A"].max() > 0.5 and ch["A"][0, 0] == 0          # cloud in the middle, sky at corners
    assert np.isclose(ch["B"][0, 0], 0.4) and ch["Z"][0, 0] == np.float32(1e10)
    r = run("render", scene, "-o", tmp_path / "a.png")
    assert r.returncode == 0, r.stderr
    png = image_io.read_png(tmp_path / "a.png")
    assert png.shape == (24, 32, 4) and np.all(png[..., 3] == 255)   # opaque: background fills


def test_validate_prints_every_problem(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "functional-clouds", "version": 1,
                               "camera": {"type": "perspective", "fov_y_deg": 400,
                                          "width": 0, "height": 10,
                                          "position": [0, 0, 0], "look_at": [0, 1, 0]},
                               "objects": [{"primitive": {"type": "cylinder", "radii": [1, 1]},
                                            "material": {"type": "volume", "density": -1}}]}))
    r = run("validate", bad)
    assert r.returncode == 2
    out = r.stdout
    for path in ("camera.fov_y_deg", "camera.width", "objects[0].bounds",
                 "objects[0].material.density"):
        assert path in out
    assert "Traceback" not in r.stderr + r.stdout
    good = small_scene(tmp_path / "good.json")
    r = run("validate", good)
    assert r.returncode == 0 and "valid" in r.stdout


def test_bad_input_gives_one_line_error_and_keeps_existing_output(tmp_path):
    out = tmp_path / "keep.png"
    out.write_bytes(b"precious")
    missing = run("render", tmp_path / "nope.json", "-o", out)
    assert missing.returncode == 2 and "not found" in missing.stderr
    broken = tmp_path / "broken.json"
    broken.write_text("{\"format\": ")
    r = run("render", broken, "-o", out)
    assert r.returncode == 2 and "line 1" in r.stderr
    nan = tmp_path / "nan.json"
    small_scene(nan)
    nan.write_text(nan.read_text().replace("2.0", "NaN"))
    r = run("render", nan, "-o", out)
    assert r.returncode == 2 and "objects[0].material.density" in r.stderr
    r = run("render", small_scene(tmp_path / "s.json"), "-o", tmp_path / "x.tiff")
    assert r.returncode == 2 and ".exr or .png" in r.stderr
    for res in (missing, r):
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert out.read_bytes() == b"precious"


def test_outputs_that_cannot_be_written_are_refused_before_the_render(tmp_path):
    """A folder named like an image, or a file where a folder should be: refused by name
    before anything renders or is written (a long render must not end in an unwritable path)."""
    scene = small_scene(tmp_path / "s.json")
    (tmp_path / "taken.png").mkdir()
    (tmp_path / "plain").write_text("a file")
    good = tmp_path / "out" / "good.exr"
    for bad, why in ((tmp_path / "taken.png", "is a folder"),
                     (tmp_path / "plain" / "x.exr", "is a file")):
        r = run("render", scene, "-o", good, "-o", bad)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert "-o" in r.stderr and str(bad) in r.stderr and why in r.stderr
        assert not good.exists()
    assert (tmp_path / "plain").read_text() == "a file"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["plain", "s.json", "taken.png"]


def test_bad_override_is_refused(tmp_path):
    r = run("render", small_scene(tmp_path / "s.json"), "-o", tmp_path / "a.png", "--width", "-3")
    assert r.returncode == 2 and "--width" in r.stderr


def test_worker_processes_from_the_command_line(tmp_path):
    """--parallel processes --threads 2 renders the image --parallel threads does (to float
    round-off) and says so with --stats; a worker's failure is a one-line error, exit code 1."""
    import os
    scene = small_scene(tmp_path / "s.json")
    outs = {}
    for mode in ("threads", "processes"):
        out = tmp_path / f"{mode}.exr"
        r = run("render", scene, "-o", out, "--threads", "2", "--parallel", mode, "--stats")
        assert r.returncode == 0, r.stderr
        assert f"2 {mode}" in r.stdout
        assert "time: setup" in r.stdout                  # where the time went
        assert ("worker 1: setup" in r.stdout) == (mode == "processes")
        outs[mode] = image_io.read_exr(out)
    assert outs["threads"]["A"].max() > 0.5
    for ch in "RGBAZ":
        assert np.abs(outs["threads"][ch] - outs["processes"][ch]).max() <= 1e-6, ch
    env = dict(os.environ, FCLOUDS_TEST_WORKER_FAILURE="the texture went away")
    r = run("render", scene, "-o", tmp_path / "f.exr", "--threads", "2", "--parallel", "processes",
            env=env)
    assert r.returncode == 1 and "the texture went away" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "f.exr").exists()


def test_stats_say_when_a_dim_image_is_rendered_at_a_finer_tolerance(tmp_path):
    """A small soft-edged cloud over black (brightness.py: Q above 2) is rendered at a finer
    tolerance than asked for; --stats says so, with the tolerance it used."""
    obj = {"name": "e", "primitive": {"type": "ellipsoid", "radii": [2, 1.5, 1]},
           "material": {"type": "volume", "density": 2.0, "edge": 0.3}}
    scene = small_scene(tmp_path / "s.json", background=[0.0, 0.0, 0.0], objects=[obj],
                        render={"tolerance": 0.01},
                        camera={"type": "perspective", "fov_y_deg": 40.0,
                                "matrix_world": look_at((0, -20, 1), (0, 0, 0)),
                                "width": 32, "height": 24})
    r = run("render", scene, "-o", tmp_path / "a.exr", "--stats")
    assert r.returncode == 0, r.stderr
    line = [ln for ln in r.stdout.splitlines() if "dim image" in ln]
    assert len(line) == 1 and "tolerance 0.01 " in line[0]
    used = float(line[0].rsplit("rendered at ", 1)[1])
    assert used < 0.01


def test_adaptive_pixels_from_the_command_line(tmp_path):
    """--adaptive-pixels off traces every pixel (--stats counts the rays); on (the default at
    tolerance 0.1) traces fewer, for an image within the tolerance of the other."""
    scene = small_scene(tmp_path / "s.json")
    rays, imgs = {}, {}
    for flag in ("on", "off"):
        out = tmp_path / f"{flag}.exr"
        r = run("render", scene, "-o", out, "--tolerance", "0.1", "--adaptive-pixels", flag,
                "--stats")
        assert r.returncode == 0, r.stderr
        rays[flag] = int(r.stdout.split("rays ")[1].split(",")[0])
        imgs[flag] = np.stack([image_io.read_exr(out)[c] for c in "RGBA"], axis=-1)
    assert rays["on"] < 0.75 * rays["off"]
    mean = imgs["off"][..., :3].mean()
    assert np.sqrt(np.mean((imgs["on"] - imgs["off"]) ** 2)) / mean <= 0.1
    r = run("render", scene, "-o", tmp_path / "x.png", "--adaptive-pixels", "maybe")
    assert r.returncode == 2 and "--adaptive-pixels" in r.stderr
