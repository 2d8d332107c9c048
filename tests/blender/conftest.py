"""Blender tests: every scenario runs in a SUBPROCESS of a bpy-capable interpreter.

Interpreters come from FCLOUDS_BPY_PYTHONS (colon-separated paths); default: the current
interpreter if it can import bpy. Each scenario gets a fresh HOME (isolated user config and
extensions) and installs the extension zip built once per session by tools/build_extension.py.
"""
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCENARIOS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "scenarios")
RESULT_TAG = "FCLOUDS_RESULT "


def bpy_pythons():
    env = os.environ.get("FCLOUDS_BPY_PYTHONS")
    if env:
        return [p for p in env.split(os.pathsep) if p]
    if importlib.util.find_spec("bpy") is not None:
        return [sys.executable]
    return []


def _label(py):
    try:
        out = subprocess.run([py, "-c", "import sys; print('py%d.%d' % sys.version_info[:2])"],
                             capture_output=True, text=True, timeout=30).stdout.strip()
        return out or os.path.basename(py)
    except (OSError, subprocess.TimeoutExpired):
        return os.path.basename(py)


PYTHONS = bpy_pythons()


def pytest_generate_tests(metafunc):
    if "bpy_python" in metafunc.fixturenames:
        if PYTHONS:
            metafunc.parametrize("bpy_python", PYTHONS, ids=[_label(p) for p in PYTHONS])
        else:
            metafunc.parametrize("bpy_python", [pytest.param(None, marks=pytest.mark.skip(
                reason="no bpy interpreter: set FCLOUDS_BPY_PYTHONS or install bpy"))])


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory):
    if not PYTHONS:
        pytest.skip("no bpy interpreter")
    out = tmp_path_factory.mktemp("dist")
    env = dict(os.environ, FCLOUDS_BPY_PYTHONS=os.pathsep.join(PYTHONS))
    cmd = [PYTHONS[0], os.path.join(ROOT, "tools", "build_extension.py"),
           "--output-dir", str(out), "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    if r.returncode != 0:   # offline: build without the bundled OpenEXR wheels
        r = subprocess.run(cmd + ["--no-wheels"], capture_output=True, text=True, timeout=300,
                           env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    zips = json.loads(r.stdout.strip().splitlines()[-1])["zips"]
    assert len(zips) == 1
    return zips[0]


def run_scenario(python, name, *args, timeout=240):
    """Run tests/blender/scenarios/<name>.py ARGS in a subprocess with a fresh HOME;
    return its JSON result (the line tagged FCLOUDS_RESULT). The HOME (an installed
    extension, ~14 MB) is removed afterwards, and kept, named in the message, when the
    scenario fails."""
    home = tempfile.mkdtemp(prefix="fclouds_home_")
    try:
        res = _run_in(home, python, name, args, timeout)
    except AssertionError as e:
        raise AssertionError(f"{e}\n(scenario HOME kept: {home})") from e
    shutil.rmtree(home, ignore_errors=True)
    return res


def _run_in(home, python, name, args, timeout):
    tmp = os.path.join(home, "tmp")          # the scenario's own temporary files go with it
    os.makedirs(tmp)
    env = dict(os.environ, HOME=home, TMPDIR=tmp, PYTHONDONTWRITEBYTECODE="1")
    env.pop("BLENDER_USER_CONFIG", None)
    env.pop("BLENDER_USER_SCRIPTS", None)
    env.pop("BLENDER_USER_EXTENSIONS", None)
    cmd = [python, os.path.join(SCENARIOS, name + ".py")] + [str(a) for a in args]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                           cwd=home)
    except subprocess.TimeoutExpired as e:
        raise AssertionError(f"scenario {name} timed out after {timeout} s:\n{e.stdout}") from e
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(RESULT_TAG)]
    if not lines:
        raise AssertionError(f"scenario {name} gave no result (exit {r.returncode}):\n"
                             f"STDOUT:\n{r.stdout[-4000:]}\nSTDERR:\n{r.stderr[-4000:]}")
    res = json.loads(lines[-1][len(RESULT_TAG):])
    res["_stdout"] = r.stdout[-3000:]
    res["_returncode"] = r.returncode
    if "error" in res:
        raise AssertionError(f"scenario {name} failed: {res['error']}\n{r.stdout[-3000:]}\n"
                             f"{r.stderr[-3000:]}")
    return res


@pytest.fixture
def scenario(bpy_python, extension_zip):
    def run(name, *args, timeout=240):
        return run_scenario(bpy_python, name, extension_zip, *args, timeout=timeout)
    return run
