#!/usr/bin/env python3
"""Build the Functional Clouds Blender extension zip without a Blender binary.

The manifest lives at the repository root while the extension code lives in ``addon/``, so this
tool stages a build directory::

    STAGE/blender_manifest.toml      (copied from the repo root)
    STAGE/__init__.py, render/, ...  (addon/* at top level; tests and __pycache__ excluded)
    STAGE/wheels/*.whl               (the wheels the manifest lists, fetched with pip download)

and runs Blender's own extension tool, ``blender_ext.py`` from an installed ``bpy`` wheel
(``<site-packages>/bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py``) with
``build --source-dir STAGE --output-dir dist/`` followed by ``validate`` on every produced zip.

Usage::

    python tools/build_extension.py [--output-dir dist] [--split-platforms]
                                    [--wheel-cache build/wheels] [--no-wheels]
                                    [--blender-ext PATH] [--keep-stage DIR]

Wheels are cached in ``--wheel-cache``; a wheel already there is not downloaded again.
``--no-wheels`` builds without the bundled OpenEXR (the stage manifest drops ``wheels``;
``platforms`` is kept), e.g. offline. Exit status 0 on success; the zip paths are printed last.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANIFEST = os.path.join(ROOT, "blender_manifest.toml")
ADDON = os.path.join(ROOT, "addon")

# wheel platform tag -> pip --platform values to try (first that works wins)
_EXCLUDE_DIRS = {"__pycache__", "tests", ".git", ".pytest_cache"}
_EXCLUDE_SUFFIXES = (".pyc", ".pyo", ".zip", ".blend1")


def _read_manifest_wheels(text: str) -> list[str]:
    """The ``wheels = [...]`` entries of a manifest (simple parser: tomllib when available)."""
    try:
        import tomllib  # Python 3.11+
        return list(tomllib.loads(text).get("wheels", []))
    except ImportError:  # pragma: no cover - Python < 3.11
        m = re.search(r"^wheels\s*=\s*\[(.*?)\]", text, re.S | re.M)
        return re.findall(r'"([^"]+)"', m.group(1)) if m else []


def _strip_wheels(text: str) -> str:
    """Remove the ``wheels = [...]`` array from manifest text (keeps everything else)."""
    return re.sub(r"^wheels\s*=\s*\[.*?\]\s*\n", "", text, flags=re.S | re.M)


def _parse_wheel_name(filename: str) -> dict:
    # {distribution}-{version}(-{build tag})?-{python tag}-{abi tag}-{platform tag}.whl
    parts = os.path.basename(filename)[:-4].split("-")
    if len(parts) not in (5, 6):
        raise SystemExit(f"build_extension: bad wheel filename {filename!r}")
    dist, ver = parts[0], parts[1]
    py, abi, plat = parts[-3], parts[-2], parts[-1]
    m = re.fullmatch(r"cp(\d)(\d+)", py)
    if not m:
        raise SystemExit(f"build_extension: unsupported python tag in {filename!r}")
    return {"dist": dist, "version": ver, "python": f"{m.group(1)}.{m.group(2)}",
            "abi": abi, "platforms": plat.split(".")}


def fetch_wheels(wheels: list[str], cache: str, pip: list[str]) -> list[str]:
    """Make sure every wheel listed in the manifest is present in ``cache``; returns paths."""
    os.makedirs(cache, exist_ok=True)
    paths = []
    for rel in wheels:
        name = os.path.basename(rel)
        dest = os.path.join(cache, name)
        if not os.path.exists(dest):
            info = _parse_wheel_name(name)
            cmd = pip + ["download", "--only-binary=:all:", "--no-deps",
                         "--python-version", info["python"], "--implementation", "cp",
                         "--abi", info["abi"], "-d", cache]
            for plat in info["platforms"]:
                cmd += ["--platform", plat]
            cmd.append(f"{info['dist']}=={info['version']}")
            print("build_extension: " + " ".join(cmd), flush=True)
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0 or not os.path.exists(dest):
                raise RuntimeError(f"could not download {name}:\n{r.stdout}\n{r.stderr}")
        paths.append(dest)
    return paths


def find_blender_ext(explicit: str | None = None) -> str:
    """Path of blender_ext.py from an installed bpy wheel (newest Blender version wins)."""
    if explicit:
        return explicit
    env = os.environ.get("FCLOUDS_BLENDER_EXT")
    if env:
        return env
    candidates = []
    import site
    dirs = list(site.getsitepackages()) + [site.getusersitepackages()] + sys.path
    for d in dirs:
        candidates += glob.glob(os.path.join(d, "bpy", "*", "scripts", "addons_core", "bl_pkg",
                                             "cli", "blender_ext.py"))
    # other interpreters the test runner knows about
    for py in os.environ.get("FCLOUDS_BPY_PYTHONS", "").split(os.pathsep):
        if py:
            venv = os.path.dirname(os.path.dirname(py))
            candidates += glob.glob(os.path.join(venv, "lib", "python3*", "site-packages", "bpy",
                                                 "*", "scripts", "addons_core", "bl_pkg", "cli",
                                                 "blender_ext.py"))
    if not candidates:
        raise SystemExit("build_extension: no bpy wheel found (need blender_ext.py); "
                         "pass --blender-ext PATH or install bpy")

    def ver(p):
        v = p.split(os.sep + "bpy" + os.sep)[1].split(os.sep)[0]
        return tuple(int(x) for x in v.split(".") if x.isdigit())
    return max(set(candidates), key=ver)


def stage(stage_dir: str, wheel_paths: list[str] | None) -> None:
    with open(MANIFEST, encoding="utf-8") as f:
        text = f.read()
    if wheel_paths is None:
        text = _strip_wheels(text)
    with open(os.path.join(stage_dir, "blender_manifest.toml"), "w", encoding="utf-8") as f:
        f.write(text)
    for dirpath, dirnames, filenames in os.walk(ADDON):
        dirnames[:] = [d for d in dirnames if d not in _EXCLUDE_DIRS and not d.startswith(".")]
        rel = os.path.relpath(dirpath, ADDON)
        out = os.path.join(stage_dir, rel) if rel != "." else stage_dir
        os.makedirs(out, exist_ok=True)
        for fn in filenames:
            if fn.endswith(_EXCLUDE_SUFFIXES) or fn.startswith("."):
                continue
            shutil.copy2(os.path.join(dirpath, fn), os.path.join(out, fn))
    if wheel_paths:
        wd = os.path.join(stage_dir, "wheels")
        os.makedirs(wd, exist_ok=True)
        for p in wheel_paths:
            shutil.copy2(p, wd)


def run_ext(blender_ext: str, args: list[str]) -> subprocess.CompletedProcess:
    cmd = [sys.executable, blender_ext] + args
    return subprocess.run(cmd, capture_output=True, text=True)


def build(output_dir: str, split_platforms: bool = False, wheel_cache: str | None = None,
          no_wheels: bool = False, blender_ext: str | None = None,
          keep_stage: str | None = None) -> list[str]:
    blender_ext = find_blender_ext(blender_ext)
    output_dir = os.path.abspath(output_dir)
    os.makedirs(output_dir, exist_ok=True)
    wheel_paths = None
    if not no_wheels:
        with open(MANIFEST, encoding="utf-8") as f:
            wheels = _read_manifest_wheels(f.read())
        cache = os.path.abspath(wheel_cache or os.path.join(ROOT, "build", "wheels"))
        wheel_paths = fetch_wheels(wheels, cache, [sys.executable, "-m", "pip"])
    tmp = tempfile.mkdtemp(prefix="fclouds_stage_")
    try:
        sdir = os.path.join(tmp, "functional_clouds")
        os.makedirs(sdir)
        stage(sdir, wheel_paths)
        before = set(glob.glob(os.path.join(output_dir, "*.zip")))
        args = ["build", "--source-dir", sdir, "--output-dir", output_dir]
        if split_platforms:
            args.append("--split-platforms")
        r = run_ext(blender_ext, args)
        sys.stdout.write(r.stdout)
        sys.stderr.write(r.stderr)
        if r.returncode != 0:
            raise RuntimeError(f"blender_ext build failed ({r.returncode})")
        zips = re.findall(r"(\S+\.zip)", r.stdout)
        zips = [z if os.path.isabs(z) else os.path.join(output_dir, os.path.basename(z))
                for z in zips]
        zips = sorted({z for z in zips if os.path.exists(z)} or
                      (set(glob.glob(os.path.join(output_dir, "*.zip"))) - before))
        if not zips:
            zips = sorted(glob.glob(os.path.join(output_dir, "functional_clouds-*.zip")))
        for z in zips:
            v = run_ext(blender_ext, ["validate", z])
            sys.stdout.write(v.stdout)
            sys.stderr.write(v.stderr)
            if v.returncode != 0:
                raise RuntimeError(f"blender_ext validate failed for {z}")
        if keep_stage:
            shutil.rmtree(keep_stage, ignore_errors=True)
            shutil.copytree(sdir, keep_stage)
        return zips
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--output-dir", default=os.path.join(ROOT, "dist"))
    ap.add_argument("--split-platforms", action="store_true",
                    help="one zip per platform (functional_clouds-0.1.0-linux_x64.zip, ...)")
    ap.add_argument("--wheel-cache", default=None,
                    help="directory caching downloaded wheels (default build/wheels)")
    ap.add_argument("--no-wheels", action="store_true",
                    help="do not bundle the OpenEXR wheels (offline builds)")
    ap.add_argument("--blender-ext", default=None, help="path of bl_pkg/cli/blender_ext.py")
    ap.add_argument("--keep-stage", default=None, help="copy the staged directory here")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    try:
        zips = build(a.output_dir, a.split_platforms, a.wheel_cache, a.no_wheels,
                     a.blender_ext, a.keep_stage)
    except RuntimeError as e:
        print(f"build_extension: error: {e}", file=sys.stderr)
        return 1
    if a.json:
        print(json.dumps({"zips": zips}))
    else:
        for z in zips:
            print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
