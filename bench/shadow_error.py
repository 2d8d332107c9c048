"""Error of the light-transmittance grids (fclouds.lighting) against exact shadow marching.

Test cloud: an ellipsoid with radii 2 x 1.5 x 1 and 12 spherical bulges (F = Q + sum f_i max(Q_i,0)^3),
soft edge s(F) = clip(-F / 0.25, 0, 1), sigma0 = 3 per unit.  For 2000 random points where the cloud
is non-zero, T from the grid is compared with T from marching toward the light (midpoint rule,
4000 steps over the whole path; converged to < 1e-5).  Prints max / RMS |dT| and the build time.

    python bench/shadow_error.py [--points 2000]
"""

import argparse
import math
import time

import numpy as np

from fclouds.lighting import LightRig

RADII = np.array([2.0, 1.5, 1.0])
SIGMA0, EDGE = 3.0, 0.25


def make_cloud(seed=4):
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(12, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs[:, 2] = np.abs(dirs[:, 2])            # bulges on the top, like a cumulus
    centres = dirs * RADII * 0.85
    radii = rng.uniform(0.45, 0.8, 12)
    amps = -rng.uniform(0.5, 1.5, 12)          # negative amplitude: F decreases -> bulge

    def F(p):
        f = ((p / RADII) ** 2).sum(1) - 1.0
        for c, r, a in zip(centres, radii, amps):
            q = 1.0 - ((p - c) ** 2).sum(1) / (r * r)
            f = f + a * np.maximum(q, 0.0) ** 3
        return f

    def density(p):
        return SIGMA0 * np.clip(-F(p) / EDGE, 0.0, 1.0)

    # a safe box: ellipsoid and every bulge sphere
    lo = np.minimum(-RADII, (centres - radii[:, None]).min(0))
    hi = np.maximum(RADII, (centres + radii[:, None]).max(0))
    return density, (lo, hi)


def exact_T(density, pts, toward_light_fn, steps=4000):
    ends, lengths = toward_light_fn(pts)
    tau = np.zeros(len(pts))
    for k in range(steps):
        t = (k + 0.5) / steps
        tau += density(pts + t * (ends - pts))
    return np.exp(-tau * lengths / steps)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=2000)
    args = ap.parse_args()
    density, box = make_cloud()
    rng = np.random.default_rng(0)
    cand = rng.uniform(box[0], box[1], (args.points * 20, 3))
    pts = cand[density(cand) > 0][: args.points]
    sun_dir = np.array([0.4, 0.25, -0.88])
    sun_dir /= np.linalg.norm(sun_dir)
    point_pos = np.array([3.0, -2.0, 3.5])

    def to_sun(p):
        return p - 12.0 * sun_dir, np.full(len(p), 12.0)

    def to_point(p):
        return np.broadcast_to(point_pos, p.shape), np.linalg.norm(point_pos - p, axis=1)

    t = time.perf_counter()
    Ts_ref = exact_T(density, pts, to_sun)
    Tp_ref = exact_T(density, pts, to_point)
    print(f"reference: {len(pts)} points, exact marching {time.perf_counter() - t:.1f} s; "
          f"mean T sun {Ts_ref.mean():.3f}, point {Tp_ref.mean():.3f}")
    print(f"{'light':6} {'tolerance':>9} {'spacing':>8} {'nodes':>9} {'build s':>8} {'max|dT|':>8} {'rms dT':>8}")
    for tol in (0.04, 0.01, 0.0025):
        for kind in ("sun", "point"):
            light = ({"type": "sun", "direction": sun_dir.tolist(), "color": [1, 1, 1], "irradiance": 1.0,
                      "angle": 0.0} if kind == "sun" else
                     {"type": "point", "position": point_pos.tolist(), "color": [1, 1, 1], "power": 1.0,
                      "radius": 0.0})
            times = []
            for _ in range(3):
                t = time.perf_counter()
                rig = LightRig([light], density, box, {"tolerance": tol, "light_grid_nodes": 2e7})
                times.append(time.perf_counter() - t)
            T = rig.transmittance_to_lights(pts)[0]
            err = np.abs(T - (Ts_ref if kind == "sun" else Tp_ref))
            print(f"{kind:6} {tol:9.4f} {rig.h_across:8.4f} {rig.stats['light_grid_nodes']:9d} "
                  f"{np.median(times):8.2f} {err.max():8.4f} {math.sqrt(np.mean(err ** 2)):8.5f}")


if __name__ == "__main__":
    main()
