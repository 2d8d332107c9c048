"""Cloud generators (addon/generators.py, no bpy): layout rules and a render of each kind."""
import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from addon import generators as g  # noqa: E402
import fclouds  # noqa: E402
import fclouds.scene  # noqa: E402

KINDS = [k for k in g.KIND_IDS if k != "CLASSIC"]
CUMULUS = [k for k in KINDS if k.startswith("CUMULUS")]


def _key(spec):
    return json.dumps(spec, sort_keys=True)


@pytest.mark.parametrize("kind", g.KIND_IDS)
def test_deterministic_per_seed(kind):
    assert _key(g.generate(kind, seed=5, size=3.0)) == _key(g.generate(kind, seed=5, size=3.0))


@pytest.mark.parametrize("kind", g.KIND_IDS)
def test_different_seeds_differ(kind):
    a, b = g.generate(kind, seed=1), g.generate(kind, seed=2)
    ca = np.array([p["center"] for p in a["perturbations"]])
    cb = np.array([p["center"] for p in b["perturbations"]])
    assert ca.shape == cb.shape and ca.size
    assert np.abs(ca - cb).max() > 1e-3


def test_kinds_differ_for_one_seed():
    keys = {_key({k: v for k, v in g.generate(k, seed=1).items() if k != "kind"})
            for k in g.KIND_IDS}
    assert len(keys) == len(g.KIND_IDS)


@pytest.mark.parametrize("kind", CUMULUS + ["STRATUS", "FOG_BANK"])
@pytest.mark.parametrize("seed", [0, 1, 7, 123])
def test_flat_base(kind, seed):
    spec = g.generate(kind, seed=seed, size=2.0)
    z0 = spec["base_z"]
    assert z0 is not None
    assert spec["bounds"]["min"][2] == pytest.approx(z0)     # clipped flat at the base plane
    for p in spec["perturbations"]:
        if p["amplitude"] < 0:                           # no bulge support below the base
            assert p["center"][2] - p["radii"][2] >= z0 - 1e-9, p


@pytest.mark.parametrize("kind", CUMULUS)
def test_cumulus_bigger_bulges_at_the_top(kind):
    for seed in range(5):
        perts = g.generate(kind, seed=seed)["perturbations"]
        z = np.array([p["center"][2] for p in perts])
        r = np.array([np.prod(p["radii"]) ** (1 / 3) for p in perts])
        first = [i for i, p in enumerate(perts) if p["name"].startswith("bump")]
        assert np.corrcoef(z[first], r[first])[0, 1] > 0.3


def test_congestus_has_cauliflower_top():
    spec = g.generate("CUMULUS_CONGESTUS", seed=3)
    cauli = [p for p in spec["perturbations"] if p["name"].startswith("cauli")]
    bumps = [p for p in spec["perturbations"] if p["name"].startswith("bump")]
    assert len(cauli) >= 9
    assert np.mean([p["center"][2] for p in cauli]) > np.mean([p["center"][2] for p in bumps])
    assert max(p["radii"][0] for p in cauli) < max(p["radii"][0] for p in bumps)
    h = g.extent(spec)[1] - g.extent(spec)[0]
    hm = g.extent(g.generate("CUMULUS_HUMILIS", seed=3))
    assert h[2] / h[0] > (hm[1] - hm[0])[2] / (hm[1] - hm[0])[0]   # taller than humilis


def test_cirrus_is_thin_inverse_and_fog_sets_layers():
    c = g.generate("CIRRUS", seed=2)
    assert c["material"]["texture_mode"] == "INVERSE"
    assert c["primitive"]["radii"][2] < 0.1 * c["primitive"]["radii"][0]
    assert any(p["rotation_z"] for p in c["perturbations"])
    # fibrous: the inverse noise is stretched along local X, and the wisps run along it
    st = c["material"]["noise_stretch"]
    assert st[0] >= 3 * max(st[1], st[2])
    wisps = [p for p in c["perturbations"] if p["name"].startswith("wisp")]
    assert abs(np.mean([p["rotation_z"] for p in wisps])) <= 0.25
    assert g.material_scene(c["material"])["texture"]["stretch"] == st
    f = g.generate("FOG_BANK", seed=2, size=2.0)
    assert f["base_z"] == 0.0
    alts = [la["altitude"] for la in f["atmosphere"]["layers"]]
    assert alts == sorted(alts) and len(alts) >= 2 and alts[0] == 0.0


@pytest.mark.parametrize("kind", KINDS)
def test_sizes_scale(kind):
    a, b = g.generate(kind, seed=4, size=1.0), g.generate(kind, seed=4, size=2.5)
    for pa, pb in zip(a["perturbations"], b["perturbations"]):
        assert np.allclose(np.array(pb["center"]), 2.5 * np.array(pa["center"]))
        assert np.allclose(np.array(pb["radii"]), 2.5 * np.array(pa["radii"]))
        assert pb["amplitude"] == pa["amplitude"]
    assert np.allclose(b["primitive"]["radii"], 2.5 * np.array(a["primitive"]["radii"]))
    assert b["material"]["density"] == pytest.approx(a["material"]["density"] / 2.5)
    lo_a, hi_a = g.extent(a)
    lo_b, hi_b = g.extent(b)
    assert np.allclose(hi_b - lo_b, 2.5 * (hi_a - lo_a))


def test_classic_matches_original_layout():
    s = g.generate("CLASSIC", seed=7, bumps=12, dims=(2.0, 1.5, 1.0))
    assert len(s["perturbations"]) == 12 and s["perturbations"][-1]["name"] == "base"
    assert s["perturbations"][-1]["amplitude"] == 2.0
    assert s["material"] is None and s["bounds"] is None


def test_bad_arguments():
    with pytest.raises(ValueError):
        g.generate("NIMBUS")
    with pytest.raises(ValueError):
        g.generate("STRATUS", size=0.0)


def test_rotated_perturbation_quadric():
    p = {"name": "w", "center": [0.3, -0.2, 0.1], "radii": [1.0, 0.2, 0.1],
         "rotation_z": 0.7, "amplitude": -1.0}
    q = g.perturbation_scene(p)["quadric"]
    c = np.array(p["center"])
    axis = np.array([np.cos(0.7), np.sin(0.7), 0.0])

    def Q(x):
        x, y, z = x
        return (q["xx"] * x * x + q["yy"] * y * y + q["zz"] * z * z + q["xy"] * x * y
                + q["xz"] * x * z + q["yz"] * y * z + q["x"] * x + q["y"] * y + q["z"] * z
                + q["c"])
    assert Q(c) == pytest.approx(1.0)
    assert Q(c + axis * 1.0) == pytest.approx(0.0, abs=1e-12)   # long axis along the rotation
    assert Q(c + np.array([0, 0, 0.1])) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("kind", g.KIND_IDS)
def test_each_kind_renders(kind):
    spec = g.generate(kind, seed=3, size=2.0)
    scene = fclouds.scene.validate(g.preview_scene(spec, 64, 36))
    r = fclouds.render_scene(scene)
    assert r.rgba.shape == (36, 64, 4)
    assert np.isfinite(r.rgba).all()
    alpha = 1.0 - r.transmittance
    assert alpha.max() > 0.3, kind
    assert (alpha > 0.05).mean() > 0.01          # not a single pixel: a visible cloud
    assert r.rgba[..., :3].max() > 0.0


def _form(spec, size):
    """Height above the base and horizontal widths of the F < 0 region (grid sampled)."""
    lo, hi = g.extent(spec)
    n = 72
    P = np.stack(np.meshgrid(*[np.linspace(lo[k], hi[k], n) for k in range(3)],
                             indexing="ij"), -1)
    inside = g.field(spec["primitive"]["radii"], spec["perturbations"], P) < 0
    inside &= P[..., 2] >= spec["base_z"]
    pts = P[inside]
    ext = pts.max(0) - pts.min(0)
    return pts[:, 2].max() - spec["base_z"], ext[0], ext[1]


@pytest.mark.parametrize("seed", [0, 1, 2, 7, 123])
def test_mediocris_about_as_tall_as_wide(seed):
    h, wx, wy = _form(g.generate("CUMULUS_MEDIOCRIS", seed=seed, size=2.0), 2.0)
    assert 0.8 <= h / max(wx, wy) and h / min(wx, wy) <= 1.3, (h, wx, wy)


@pytest.mark.parametrize("seed", [0, 1, 2, 7, 123])
def test_congestus_towering(seed):
    h, wx, wy = _form(g.generate("CUMULUS_CONGESTUS", seed=seed, size=2.0), 2.0)
    assert h / max(wx, wy) > 1.2, (h, wx, wy)


@pytest.mark.parametrize("seed", [0, 1, 3, 7])
def test_congestus_top_bumps_attached(seed):
    spec = g.generate("CUMULUS_CONGESTUS", seed=seed, size=2.0)
    radii, perts = spec["primitive"]["radii"], spec["perturbations"]
    for i, p in enumerate(perts):
        # every bump (the cauliflower ones included) has its centre inside the form
        # made by the others: it grows out of its parent, it does not float above it
        if p["amplitude"] < 0:
            assert g.field(radii, perts, np.array(p["center"]), skip=i) < 0, p["name"]
    cauli = [i for i, p in enumerate(perts) if p["name"].startswith("cauli")]
    # and they overlap their neighbours (each one's centre is inside another's support)
    for i in cauli:
        c = np.array(perts[i]["center"])
        near = [j for j, q in enumerate(perts) if j != i and q["amplitude"] < 0
                and (((c - q["center"]) / np.array(q["radii"])) ** 2).sum() < 1]
        assert near, perts[i]["name"]


def _support(p, P):
    """Points of P inside the support (Q_i > 0) of perturbation p (rotated about Z)."""
    d = P - np.array(p["center"])
    t = p["rotation_z"]
    ct, st = np.cos(t), np.sin(t)
    d = np.stack([ct * d[:, 0] + st * d[:, 1], -st * d[:, 0] + ct * d[:, 1], d[:, 2]], -1)
    return ((d / np.array(p["radii"])) ** 2).sum(-1) < 1.0


@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_cirrus_density_only_in_the_wisps(seed):
    spec = g.generate("CIRRUS", seed=seed, size=2.0)
    radii, perts = spec["primitive"]["radii"], spec["perturbations"]
    lo, hi = g.extent(spec)
    P = lo + (hi - lo) * np.random.default_rng(0).random((200_000, 3))
    dense = g.field(radii, perts, P) < 0
    wisps = [p for p in perts if p["name"].startswith("wisp")]
    in_wisp = np.zeros(len(P), bool)
    for p in wisps:
        in_wisp |= _support(p, P)
    assert dense.sum() > 100                             # there is cloud
    assert (dense & ~in_wisp).sum() <= 0.01 * dense.sum()   # the base carries none of it
    # separate streaks: a line across the streak direction crosses several dense runs
    ang = np.mean([p["rotation_z"] for p in wisps])
    across = np.array([-np.sin(ang), np.cos(ang), 0.0])
    best = 0
    for z in np.linspace(-0.05, 0.05, 5):
        line = np.linspace(-2.0, 2.0, 2000)[:, None] * across + [0.0, 0.0, z]
        d = (g.field(radii, perts, line) < 0).astype(int)
        best = max(best, int((np.diff(d) == 1).sum()))
    assert best >= 3


@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_cirrus_wisps_are_hooked_tapering_chains(seed):
    """Each wisp is a chain of overlapping segments: straight at its head, curling off at its
    tail the same way for every wisp (one wind shear), thinner towards the tail; neighbouring
    segments overlap, so a chain is one streak."""
    spec = g.generate("CIRRUS", seed=seed, size=2.0)
    chains = {}
    for p in spec["perturbations"]:
        if p["name"].startswith("wisp"):
            chains.setdefault(p["name"].split(".")[1], []).append(p)
    assert len(chains) >= 4
    turns = []
    for segs in chains.values():
        segs.sort(key=lambda p: int(p["name"].split(".")[2]))
        assert len(segs) >= 4
        w = [p["radii"][1] for p in segs]
        assert all(a > b for a, b in zip(w, w[1:]))                      # tapering
        ang = [p["rotation_z"] for p in segs]
        turns.append(ang[-1] - ang[0])
        assert abs(ang[1] - ang[0]) < abs(ang[-1] - ang[-2])             # curls at the tail
        for a, b in zip(segs, segs[1:]):
            gap = np.linalg.norm(np.subtract(b["center"], a["center"]))
            assert gap < a["radii"][0] + b["radii"][0]                   # overlapping
    assert all(t > 0.1 for t in turns) or all(t < -0.1 for t in turns)  # one way
