
import numpy as np
import pytest

from fclouds import textures
from fclouds.errors import SceneError
from fclouds.textures import Texture, bake_noise, make_texture, octave_cells, trilinear


def noise_spec(**kw):
    spec = {"type": "noise", "seed": 7, "frequency": 0.8, "octaves": 4, "gain": 0.5,
            "lacunarity": 2.0, "offset": [0.0, 0.0, 0.0], "resolution": 32}
    spec.update(kw)
    return spec


def save_grid(tmp_path, arr, name="g.npy"):
    np.save(tmp_path / name, np.asarray(arr, dtype=np.float32))
    return name


def grid_tex(tmp_path, arr, size=(2.0, 4.0, 6.0), wrap="repeat"):
    name = save_grid(tmp_path, arr)
    return make_texture({"type": "grid", "file": name, "size": list(size), "wrap": wrap},
                        base_dir=tmp_path)


def centres(shape, size):
    """Object-space cell centres of every cell, (N, 3), C order of the grid."""
    axes = [-s / 2 + (np.arange(n) + 0.5) * s / n for n, s in zip(shape, size)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def scalar_trilinear(grid, g, wrap):
    """Direct scalar reference: value grid[i,j,k] at index coordinate (i,j,k)."""
    n = grid.shape
    idx, w = [], []
    for a in range(3):
        x = g[a]
        if wrap == "clamp":
            x = min(max(x, 0.0), n[a] - 1.0)
        i0 = int(np.floor(x))
        f = x - i0
        if wrap == "repeat":
            idx.append(((i0 % n[a]), ((i0 + 1) % n[a])))
        else:
            idx.append((min(i0, n[a] - 1), min(i0 + 1, n[a] - 1)))
        w.append((1.0 - f, f))
    total = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                total += (w[0][dx] * w[1][dy] * w[2][dz]
                          * float(grid[idx[0][dx], idx[1][dy], idx[2][dz]]))
    return total


# ------------------------------------------------------------------ grid textures


@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test_grid_cell_centres_exact(tmp_path, wrap):
    rng = np.random.default_rng(0)
    arr = rng.random((5, 6, 7)).astype(np.float32)
    size = (2.0, 4.0, 6.0)
    tex = grid_tex(tmp_path, arr, size, wrap)
    pts = centres(arr.shape, size)
    np.testing.assert_allclose(tex.sample(pts), arr.reshape(-1), rtol=0, atol=1e-6)
    np.testing.assert_allclose(tex.sample(pts.astype(np.float32)), arr.reshape(-1),
                               rtol=0, atol=1e-6)
    assert tex.value_range == (float(arr.min()), float(arr.max()))
    assert tex.cell_size == pytest.approx(min(2.0 / 5, 4.0 / 6, 6.0 / 7))


def test_grid_halfway_mean(tmp_path):
    rng = np.random.default_rng(1)
    arr = rng.random((4, 4, 4)).astype(np.float32)
    size = (4.0, 4.0, 4.0)                      # cell size 1, centres at -1.5 .. 1.5
    tex = grid_tex(tmp_path, arr, size)
    for a in range(3):
        p = np.array([[-1.5, -0.5, 0.5]])
        q = p.copy()
        q[0, a] += 0.5
        i = tuple(int(v + 1.5) for v in p[0])
        j = list(i)
        j[a] += 1
        expect = 0.5 * (arr[i] + arr[tuple(j)])
        assert tex.sample(q)[0] == pytest.approx(expect, abs=1e-6)


def test_grid_repeat_wraps(tmp_path):
    rng = np.random.default_rng(2)
    arr = rng.random((4, 5, 6)).astype(np.float32)
    size = np.array([2.0, 3.0, 5.0])
    tex = grid_tex(tmp_path, arr, size, "repeat")
    pts = rng.uniform(-10, 10, (1000, 3))
    base = tex.sample(pts)
    for a in range(3):
        shifted = pts.copy()
        shifted[:, a] += size[a]
        np.testing.assert_allclose(tex.sample(shifted), base, atol=1e-5)
        shifted[:, a] -= 3 * size[a]
        np.testing.assert_allclose(tex.sample(shifted), base, atol=1e-5)
    # between the last and the (wrapped) first centre along x: the mean of both
    p = np.array([[size[0] / 2, -size[1] / 2 + 0.5 * size[1] / 5, -size[2] / 2 + 0.5 * size[2] / 6]])
    assert tex.sample(p)[0] == pytest.approx(0.5 * (arr[-1, 0, 0] + arr[0, 0, 0]), abs=1e-6)


def test_grid_clamp_holds_edges(tmp_path):
    rng = np.random.default_rng(3)
    arr = rng.random((4, 4, 4)).astype(np.float32)
    tex = grid_tex(tmp_path, arr, (4.0, 4.0, 4.0), "clamp")
    # beyond the outermost centres (±1.5) the edge cells are held
    for x, i in ((-1.5, 0), (-1.7, 0), (-100.0, 0), (1.5, 3), (1.9, 3), (50.0, 3)):
        p = np.array([[x, -0.5, 0.5]])
        assert tex.sample(p)[0] == pytest.approx(arr[i, 1, 2], abs=1e-6)
    corner = tex.sample(np.array([[9.0, 9.0, -9.0]]))[0]
    assert corner == pytest.approx(arr[3, 3, 0], abs=1e-6)


def test_linear_ramp_reproduced(tmp_path):
    n = (6, 7, 8)
    i, j, k = np.meshgrid(*[np.arange(m) for m in n], indexing="ij")
    ramp = (0.05 + 0.03 * i + 0.04 * j + 0.05 * k).astype(np.float32)
    assert ramp.max() <= 1.0
    size = (3.0, 3.5, 4.0)
    for wrap in ("repeat", "clamp"):
        tex = grid_tex(tmp_path, ramp, size, wrap)
        rng = np.random.default_rng(4)
        # strictly inside the hull of the cell centres
        lo = np.array([-s / 2 + 0.5 * s / m for s, m in zip(size, n)])
        hi = -lo
        pts = rng.uniform(lo, hi, (5000, 3))
        g = (pts + np.array(size) / 2) / np.array(size) * np.array(n) - 0.5
        expect = 0.05 + 0.03 * g[:, 0] + 0.04 * g[:, 1] + 0.05 * g[:, 2]
        np.testing.assert_allclose(tex.sample(pts), expect, atol=2e-6)


@pytest.mark.parametrize("wrap", ["repeat", "clamp"])
def test_trilinear_against_scalar_reference(wrap):
    rng = np.random.default_rng(5)
    grid = rng.random((5, 3, 4)).astype(np.float32)
    coords = rng.uniform(-7, 9, (400, 3))
    coords[:10] = np.round(coords[:10])                 # exact lattice points too
    got = trilinear(grid, coords, wrap)
    ref = np.array([scalar_trilinear(grid, c, wrap) for c in coords])
    np.testing.assert_allclose(got, ref, atol=2e-6)
    got32 = trilinear(grid, coords.astype(np.float32), wrap)
    np.testing.assert_allclose(got32, ref, atol=2e-5)


def test_trilinear_large_chunked_matches_unchunked():
    rng = np.random.default_rng(6)
    grid = rng.random((8, 8, 8)).astype(np.float32)
    coords = rng.uniform(-20, 20, (textures._CHUNK * 2 + 17, 3))
    got = trilinear(grid, coords)
    sub = rng.choice(len(coords), 200, replace=False)
    ref = np.array([scalar_trilinear(grid, coords[s], "repeat") for s in sub])
    np.testing.assert_allclose(got[sub], ref, atol=2e-6)


def test_unpacked_fallback_matches(monkeypatch):
    rng = np.random.default_rng(7)
    grid = rng.random((6, 5, 4)).astype(np.float32)
    coords = rng.uniform(-9, 9, (3000, 3))
    for wrap in ("repeat", "clamp"):
        packed = Texture(grid, 1.0, 0.0, wrap)
        monkeypatch.setattr(Texture, "PACK_LIMIT_BYTES", 0)
        flat = Texture(grid, 1.0, 0.0, wrap)
        monkeypatch.undo()
        assert packed._packed is not None and flat._packed is None
        np.testing.assert_array_equal(packed.sample(coords), flat.sample(coords))


def test_grid_axis_of_length_one(tmp_path):
    arr = np.array([[[0.2, 0.6]]], dtype=np.float32)           # shape (1, 1, 2)
    for wrap in ("repeat", "clamp"):
        tex = grid_tex(tmp_path, arr, (1.0, 1.0, 2.0), wrap)
        v = tex.sample(np.array([[0.3, -0.2, -0.5], [5.0, 5.0, 0.5], [0.0, 0.0, 0.0]]))
        np.testing.assert_allclose(v, [0.2, 0.6, 0.4], atol=1e-6)


def test_grid_file_errors(tmp_path):
    with pytest.raises(SceneError) as e:
        make_texture({"type": "grid", "file": "missing.npy", "size": [1, 1, 1],
                      "wrap": "repeat"}, base_dir=tmp_path)
    assert e.value.path == "texture.file"
    (tmp_path / "junk.npy").write_bytes(b"not a numpy file")
    np.save(tmp_path / "flat.npy", np.zeros((4, 4), np.float32))
    np.save(tmp_path / "big.npy", np.full((2, 2, 2), 1.5, np.float32))
    np.save(tmp_path / "nan.npy", np.full((2, 2, 2), np.nan, np.float32))
    for name in ("junk.npy", "flat.npy", "big.npy", "nan.npy"):
        with pytest.raises(SceneError) as e:
            make_texture({"type": "grid", "file": name, "size": [1, 1, 1],
                          "wrap": "clamp"}, base_dir=tmp_path)
        assert e.value.path == "texture.file"


def test_sample_returns_float32_in_range(tmp_path):
    arr = np.random.default_rng(8).random((3, 3, 3))
    tex = grid_tex(tmp_path, arr)
    v = tex.sample(np.random.default_rng(9).normal(0, 5, (100, 3)))
    assert v.dtype == np.float32 and v.shape == (100,)
    assert v.min() >= 0.0 and v.max() <= 1.0
    assert tex.sample(np.zeros((0, 3))).shape == (0,)


# ------------------------------------------------------------------ noise


def test_noise_periodic_over_one_tile():
    spec = noise_spec(frequency=0.8, offset=[0.3, -1.2, 2.5])
    tex = make_texture(spec)
    tile = 4.0 / spec["frequency"]
    rng = np.random.default_rng(10)
    pts = rng.uniform(-10, 10, (2000, 3))
    base = tex.sample(pts)
    for a in range(3):
        shifted = pts.copy()
        shifted[:, a] += tile
        np.testing.assert_allclose(tex.sample(shifted), base, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tex.sample(pts - tile), base, rtol=0, atol=1e-6)


def test_baked_grid_itself_is_periodic_noise():
    """The baked tile joins seamlessly with itself (no jump across the wrap)."""
    g32 = bake_noise(3, 2, 0.5, 2.0, 32)
    assert g32.shape == (32, 32, 32) and g32.dtype == np.float32
    # continuity across the wrap: neighbour differences over the seam are like inside
    d_in = np.abs(np.diff(g32, axis=0)).mean()
    d_seam = np.abs(g32[0] - g32[-1]).mean()
    assert d_seam < 3 * d_in


def test_noise_deterministic_and_seeded():
    pts = np.random.default_rng(11).uniform(-5, 5, (1000, 3))
    a = make_texture(noise_spec(seed=1)).sample(pts)
    textures.clear_cache()
    b = make_texture(noise_spec(seed=1)).sample(pts)
    c = make_texture(noise_spec(seed=2)).sample(pts)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 0.05


def test_noise_range_and_spread():
    tex = make_texture(noise_spec(resolution=48))
    v = tex.sample(np.random.default_rng(12).uniform(-20, 20, (20000, 3)))
    assert v.dtype == np.float32
    assert v.min() >= 0.0 and v.max() <= 1.0
    assert v.std() > 0.05
    g = tex.grid
    assert g.min() >= 0.0 and g.max() <= 1.0
    # histogram-equalised: roughly uniform
    hist = np.histogram(g, bins=10, range=(0, 1))[0] / g.size
    assert np.all(np.abs(hist - 0.1) < 0.03)
    lo, hi = tex.value_range
    assert 0.0 <= lo < 0.05 and 0.95 < hi <= 1.0


def test_noise_offset_shifts_exactly():
    rng = np.random.default_rng(13)
    pts = rng.uniform(-5, 5, (1000, 3))
    off = np.array([0.37, -2.1, 5.3])
    a = make_texture(noise_spec(offset=off.tolist())).sample(pts)
    b = make_texture(noise_spec()).sample(pts + off)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


def test_noise_frequency_scales_tile():
    pts = np.random.default_rng(14).uniform(-5, 5, (500, 3))
    a = make_texture(noise_spec(frequency=2.0)).sample(pts)
    b = make_texture(noise_spec(frequency=1.0)).sample(pts * 2.0)
    np.testing.assert_allclose(a, b, atol=1e-6)
    tex = make_texture(noise_spec(frequency=2.0, resolution=32))
    assert tex.cell_size == pytest.approx(4.0 / 2.0 / 32)


def test_noise_stretch_lengthens_features_along_each_axis():
    """stretch [sx, sy, sz]: the value at X is the unstretched noise's at (X + offset) / stretch,
    so features are sx times longer along x; the finest cell (the step's feature size) is the
    shortest axis's."""
    pts = np.random.default_rng(15).uniform(-5, 5, (800, 3))
    st, off = np.array([6.0, 1.0, 0.5]), np.array([0.4, -1.3, 2.2])
    a = make_texture(noise_spec(stretch=st.tolist(), offset=off.tolist())).sample(pts)
    b = make_texture(noise_spec()).sample((pts + off) / st)
    np.testing.assert_allclose(a, b, atol=1e-6)
    tex = make_texture(noise_spec(stretch=st.tolist(), frequency=2.0, resolution=32))
    assert tex.cell_size == pytest.approx(4.0 / 2.0 / 32 * 0.5)
    # fibres: along x the noise changes far more slowly than across
    x = np.linspace(0, 3, 600)
    along = make_texture(noise_spec(stretch=[6.0, 1.0, 1.0])).sample(np.stack([x, 0 * x + 0.3, 0 * x], 1))
    across = make_texture(noise_spec(stretch=[6.0, 1.0, 1.0])).sample(np.stack([0 * x, x + 0.3, 0 * x], 1))
    assert np.abs(np.diff(along)).mean() < 0.3 * np.abs(np.diff(across)).mean()


def test_noise_not_constant_along_smooth_path():
    tex = make_texture(noise_spec(resolution=32))
    x = np.linspace(0, 4 / 0.8, 400)
    v = tex.sample(np.stack([x, 0 * x + 0.3, 0 * x + 0.7], axis=1))
    assert v.std() > 0.05
    # trilinear of a smooth grid: small steps give small changes
    assert np.abs(np.diff(v)).max() < 0.25


def test_octave_cells_rounded_and_capped():
    assert octave_cells(4, 2.0) == [4, 8, 16, 32]
    assert octave_cells(5, 1.7) == [4, 7, 12, 20, 33]
    assert octave_cells(5, 2.0, resolution=32) == [4, 8, 16]   # finer than n/2 skipped
    g = bake_noise(5, 6, 0.5, 1.7, 24)                          # non-integer lacunarity works
    assert g.shape == (24, 24, 24)


def test_noise_cache_lru():
    textures.clear_cache()
    g1 = bake_noise(1, 2, 0.5, 2.0, 16)
    assert bake_noise(1, 2, 0.5, 2.0, 16) is g1
    for s in range(2, 12):
        bake_noise(s, 2, 0.5, 2.0, 16)
    assert len(textures._noise_cache) <= 8
    assert bake_noise(1, 2, 0.5, 2.0, 16) is not g1


def test_unknown_type():
    with pytest.raises(SceneError) as e:
        make_texture({"type": "voronoi"})
    assert e.value.path == "texture.type"



def test_textures_of_one_baked_tile_share_its_tables():
    """A re-render builds its textures afresh; those of one baked noise tile (read-only, from the
    bake cache) share the tile's corner tables and derived values instead of rebuilding them,
    sample the same values, and the sharing ends with the tile.  A writeable grid (loaded from
    a file each render) gets tables of its own."""
    import gc
    spec = {"type": "noise", "seed": 11, "frequency": 1.3, "octaves": 3, "resolution": 16}
    a = make_texture(spec)
    b = make_texture(dict(spec, offset=[0.3, 0.1, 0.0]))
    assert a.grid is b.grid and not a.grid.flags.writeable
    assert a._packed is b._packed and a.derived is b.derived
    fresh = Texture(np.array(a.grid), a.scale, a.bias, "repeat")
    assert fresh.grid.flags.writeable and fresh._packed is not a._packed
    pts = np.random.default_rng(2).uniform(-3, 3, (500, 3))
    np.testing.assert_array_equal(fresh.sample(pts), a.sample(pts))
    g = np.array(a.grid)
    g.setflags(write=False)
    n0 = len(textures._prepared_cache)
    Texture(g, 1.0, 0.0, "clamp")
    assert len(textures._prepared_cache) == n0 + 1
    del g
    gc.collect()
    assert len(textures._prepared_cache) == n0
