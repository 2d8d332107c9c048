"""Camera: pixel rays, the perspective transform and its inverse, frustum cells.

Camera space follows Blender: the camera looks down its local -Z with +Y up.  A point on the ray of
screen position (sx, sy) is, in camera space,

    perspective:   (sx * t, sy * t, -t)        orthographic:  (sx, sy, -t)

so the ray parameter ``t`` is the camera-space depth for both.  The world length of a step dt along
the ray is ``dt * |R (sx, sy, -1)|`` (perspective) or ``dt`` (orthographic): this is how a segment's
length is mapped back through the perspective transform (the seed's formula 9).

Pixel coordinates are continuous: x in [0, width] to the right, y in [0, height] downwards, so pixel
(i, j) spans [i, i+1] x [j, j+1] and row j = 0 is the top of the image.  The screen position of a
pixel coordinate is linear in it::

    sx = (2 x / W - 1 + 2 shift_x max(W, H) / W) * half_x
    sy = (1 - 2 y / H + 2 shift_y max(W, H) / H) * half_y

with half_x = tan(fov_x / 2), half_y = tan(fov_y / 2) (perspective; tan(fov_x/2) =
tan(fov_y/2) W / H) or half the orthographic frame in world units.
"""

import math

import numpy as np

from .quadrics import transform


def _orthonormal(R):
    """Nearest rotation to R (drops any scale or shear of the camera's matrix)."""
    U, _, Vt = np.linalg.svd(R)
    Q = U @ Vt
    if np.linalg.det(Q) < 0:
        U[:, -1] *= -1
        Q = U @ Vt
    return Q


class Camera:
    def __init__(self, cam, width=None, height=None):
        self.width = int(width if width is not None else cam["width"])
        self.height = int(height if height is not None else cam["height"])
        M = np.asarray(cam["matrix_world"], dtype=np.float64)
        self.R = _orthonormal(M[:3, :3])           # camera -> world rotation
        self.eye = M[:3, 3].copy()
        self.perspective = cam["type"] == "perspective"
        self.near = float(cam.get("near", 0.01))
        self.far = float(cam.get("far", 1000.0))
        W, H = self.width, self.height
        if self.perspective:
            self.half_y = math.tan(math.radians(float(cam["fov_y_deg"])) / 2.0)
        else:
            self.half_y = float(cam["ortho_height"]) / 2.0
        self.half_x = self.half_y * W / H
        shift = cam.get("shift", [0.0, 0.0])
        big = max(W, H)
        self.off_x = 2.0 * float(shift[0]) * big / W
        self.off_y = 2.0 * float(shift[1]) * big / H
        # world -> camera
        self.world_to_camera = np.eye(4)
        self.world_to_camera[:3, :3] = self.R.T
        self.world_to_camera[:3, 3] = -self.R.T @ self.eye
        self.camera_to_world = np.linalg.inv(self.world_to_camera)

    # screen mapping ---------------------------------------------------------------------------
    def screen(self, x, y):
        sx = (2.0 * np.asarray(x, dtype=np.float64) / self.width - 1.0 + self.off_x) * self.half_x
        sy = (1.0 - 2.0 * np.asarray(y, dtype=np.float64) / self.height + self.off_y) * self.half_y
        return sx, sy

    def pixel_of_screen(self, sx, sy):
        """Inverse of ``screen``: continuous pixel coordinates of screen positions."""
        x = (np.asarray(sx) / self.half_x - self.off_x + 1.0) * self.width / 2.0
        y = (1.0 + self.off_y - np.asarray(sy) / self.half_y) * self.height / 2.0
        return x, y

    def camera_points(self, sx, sy, t):
        """Camera-space points (..., 3) at screen positions and depths (broadcast)."""
        sx, sy, t = np.broadcast_arrays(np.asarray(sx, float), np.asarray(sy, float),
                                        np.asarray(t, float))
        if self.perspective:
            return np.stack([sx * t, sy * t, -t], axis=-1)
        return np.stack([sx, sy, -t], axis=-1)

    def project(self, points_world):
        """Perspective transform: world points (n, 3) -> (pixel x, pixel y, depth t)."""
        pc = transform(np.asarray(points_world, float) - self.eye, self.R.T)
        t = -pc[:, 2]
        if self.perspective:
            with np.errstate(divide="ignore", invalid="ignore"):
                sx, sy = pc[:, 0] / t, pc[:, 1] / t
        else:
            sx, sy = pc[:, 0], pc[:, 1]
        x, y = self.pixel_of_screen(sx, sy)
        return x, y, t

    def unproject(self, x, y, t):
        """Inverse perspective transform: pixel coordinates and depth -> world points."""
        sx, sy = self.screen(x, y)
        return transform(self.camera_points(sx, sy, t), self.R, self.eye)

    # rays -------------------------------------------------------------------------------------
    def rays(self, x, y):
        """World rays through continuous pixel positions (n,).

        Returns (origins (n, 3), directions (n, 3)) with the point at depth t being
        origin + t * direction; |direction| is the world length per unit depth."""
        sx, sy = self.screen(x, y)
        n = sx.shape[0]
        if self.perspective:
            dc = np.stack([sx, sy, -np.ones(n)], axis=1)
            return np.broadcast_to(self.eye, (n, 3)).copy(), transform(dc, self.R)
        oc = np.stack([sx, sy, np.zeros(n)], axis=1)
        return transform(oc, self.R, self.eye), np.broadcast_to(-self.R[:, 2], (n, 3)).copy()

    def cell_corners(self, x0, y0, x1, y1, t0, t1):
        """Camera-space corners (m, 8, 3) of frustum cells: pixel rectangles x depth ranges.

        Each cell is a convex hexahedron (its side faces are planes through the eye), so linear
        functions attain their extremes over it at these corners."""
        sx0, sy0 = self.screen(x0, y0)
        sx1, sy1 = self.screen(x1, y1)
        SX = np.stack([sx0, sx1, sx0, sx1, sx0, sx1, sx0, sx1], axis=1)
        SY = np.stack([sy0, sy0, sy1, sy1, sy0, sy0, sy1, sy1], axis=1)
        T = np.stack([t0, t0, t0, t0, t1, t1, t1, t1], axis=1)
        return self.camera_points(SX, SY, T)

    def lateral_size(self, npix, t):
        """World size of ``npix`` pixels at depth t (the cell's footprint)."""
        per_px = 2.0 * self.half_y / self.height
        if self.perspective:
            return npix * per_px * t
        return npix * per_px * np.ones_like(t)
