"""Analytic label samplers for tests and benchmarks (no dependency on rsv_drake.phantom's geometry).

:class:`AnalyticNeck` is a flat-skinned anterior neck in the phantom frame N: the skin surface is
the plane z = 0, tissue lies at z < 0 (depth t = -z below the skin), x runs along the neck axis and
y left-right. From the skin inward: skin, subcutaneous fat, strap muscles, the thyroid (two lobes as
elliptic cylinders along x joined by an isthmus), the trachea behind the isthmus (cartilage ring
around air), common carotids and internal jugular veins lateral to the lobes, a cyst in the right
lobe, sternocleidomastoid muscles, a vertebral body (bone) deep in the middle, soft tissue
elsewhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rsv_drake.phantom.labels import TISSUE_IDS

_ID = TISSUE_IDS


def probe_pose(
    x_m: float = 0.0, y_m: float = 0.0, face_z_m: float = 0.0, roll_rad: float = 0.0
) -> np.ndarray:
    """X_NP of a probe looking down -N z with its face centre at (x, y, face_z) in N.

    P x = N x (elevation along the neck axis), P z = -N z (into the neck); ``roll_rad`` rotates
    the probe about its own x axis (the paper's shadow-correction rotation).
    """
    R0 = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    X = np.eye(4)
    X[:3, :3] = R0 @ Rx
    X[:3, 3] = [x_m, y_m, face_z_m]
    return X


@dataclass(frozen=True)
class AnalyticNeck:
    """Callable label sampler of a simple anterior neck (lengths in m, depths below the skin)."""

    skin_m: float = 0.002
    fat_m: float = 0.003
    strap_m: float = 0.004
    lobe_y_m: float = 0.013  # lobe centres at y = +-lobe_y
    lobe_depth_m: float = 0.017
    lobe_semi_y_m: float = 0.009
    lobe_semi_t_m: float = 0.007
    isthmus_half_width_m: float = 0.008
    isthmus_top_m: float = 0.009
    isthmus_bottom_m: float = 0.0125
    trachea_depth_m: float = 0.0235
    trachea_radius_m: float = 0.010
    cartilage_m: float = 0.0015
    carotid_y_m: float = 0.026
    carotid_depth_m: float = 0.022
    carotid_radius_m: float = 0.0035
    jugular_y_m: float = 0.033
    jugular_depth_m: float = 0.017
    jugular_radius_m: float = 0.005
    cyst_center_m: tuple[float, float, float] = (0.005, -0.014, -0.018)
    cyst_radius_m: float = 0.003
    scm_y_m: float = 0.030
    scm_depth_m: float = 0.009
    scm_semi_y_m: float = 0.008
    scm_semi_t_m: float = 0.0035
    bone_depth_m: float = 0.040
    bone_half_width_m: float = 0.014

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float)
        y = p[..., 1]
        t = -p[..., 2]
        ay = np.abs(y)
        out = np.full(p.shape[:-1], _ID["soft_tissue"], dtype=np.uint8)
        t1 = self.skin_m
        t2 = t1 + self.fat_m
        t3 = t2 + self.strap_m
        out[t < t3] = _ID["strap_muscle"]
        out[t < t2] = _ID["fat"]
        out[t < t1] = _ID["skin"]
        scm = ((ay - self.scm_y_m) / self.scm_semi_y_m) ** 2 + (
            (t - self.scm_depth_m) / self.scm_semi_t_m
        ) ** 2
        out[(scm < 1.0) & (t >= t2)] = _ID["sternocleidomastoid"]
        lobe = ((ay - self.lobe_y_m) / self.lobe_semi_y_m) ** 2 + (
            (t - self.lobe_depth_m) / self.lobe_semi_t_m
        ) ** 2
        isthmus = (ay < self.isthmus_half_width_m) & (t >= self.isthmus_top_m)
        isthmus &= t < self.isthmus_bottom_m
        out[(lobe < 1.0) | isthmus] = _ID["thyroid"]
        cyst = np.sum((p - np.asarray(self.cyst_center_m)) ** 2, axis=-1) < self.cyst_radius_m**2
        out[cyst] = _ID["cyst"]
        r_tr = np.hypot(y, t - self.trachea_depth_m)
        out[r_tr < self.trachea_radius_m] = _ID["cartilage"]
        out[r_tr < self.trachea_radius_m - self.cartilage_m] = _ID["trachea_air"]
        r_ca = np.hypot(ay - self.carotid_y_m, t - self.carotid_depth_m)
        out[r_ca < self.carotid_radius_m] = _ID["carotid"]
        r_ju = np.hypot(ay - self.jugular_y_m, t - self.jugular_depth_m)
        out[r_ju < self.jugular_radius_m] = _ID["jugular"]
        out[(t > self.bone_depth_m) & (ay < self.bone_half_width_m)] = _ID["bone"]
        out[t < 0.0] = _ID["outside"]
        return out

    def voxelize(
        self, spacing_m: float = 0.2e-3, half_extent_m: tuple[float, float, float] = (0.02, 0.045)
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Label volume of the neck: (volume uint8, origin_m, spacing_m) for VolumeLabelSampler.

        Covers |x| <= half_extent[0], |y| <= half_extent[1], z in [-50 mm, +5 mm].
        """
        hx, hy = half_extent_m
        xs = np.arange(-hx, hx + 1e-12, spacing_m)
        ys = np.arange(-hy, hy + 1e-12, spacing_m)
        zs = np.arange(-0.050, 0.005 + 1e-12, spacing_m)
        vol = np.empty((xs.size, ys.size, zs.size), dtype=np.uint8)
        grid = np.stack(np.meshgrid(ys, zs, indexing="ij"), axis=-1)
        pts = np.empty(grid.shape[:-1] + (3,))
        pts[..., 1:] = grid
        for i, x in enumerate(xs):
            pts[..., 0] = x
            vol[i] = self(pts)
        return vol, np.array([xs[0], ys[0], zs[0]]), np.full(3, spacing_m)


def homogeneous_sampler(tissue: str = "thyroid", skin_z_m: float = 0.0):
    """Label sampler: ``tissue`` everywhere below the plane z = skin_z, outside above."""
    tid = TISSUE_IDS[tissue]

    def sample(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points)
        return np.where(p[..., 2] <= skin_z_m, tid, TISSUE_IDS["outside"]).astype(np.uint8)

    return sample
