"""Procedural scenes as triangle meshes, built around a planned path.

Objects (trees, bushes, walls, kerbs) are placed at random with a clearance from the
path, so the robot never drives through them, and are left out near a chosen stretch
of the path (and thinned over a second open radius beyond) to make LiDAR registration
degenerate there. The mesh is assembled from a few primitive templates (open3d
TriangleMesh) with numpy, then put into one Open3D RaycastingScene.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from kiss_imu.config.sim import SceneParams
from kiss_imu.sim.terrain import Terrain

log = logging.getLogger(__name__)


def _o3d():
    try:
        import open3d as o3d
    except OSError as exc:  # the wheel links libusb-1.0
        raise ImportError(f"open3d cannot load ({exc}); install libusb-1.0 (scripts/setup.sh does)") from exc
    return o3d


@dataclass
class MeshParts:
    """Vertices and triangles accumulated from primitives (float64, int32)."""

    vertices: list
    triangles: list
    n: int = 0

    def add(self, v: np.ndarray, f: np.ndarray) -> None:
        self.vertices.append(v)
        self.triangles.append(f + self.n)
        self.n += len(v)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.vstack(self.vertices), np.vstack(self.triangles).astype(np.int32)


def _templates():
    o3d = _o3d()
    cyl = o3d.geometry.TriangleMesh.create_cylinder(radius=1.0, height=1.0, resolution=8, split=1)
    sph = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=5)
    box = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
    box.translate((-0.5, -0.5, 0.0))  # centred in x, y; base at z = 0
    cyl.translate((0.0, 0.0, 0.5))  # base at z = 0
    return {name: (np.asarray(m.vertices), np.asarray(m.triangles))
            for name, m in (("cyl", cyl), ("sph", sph), ("box", box))}


def ground_mesh(terrain: Terrain, lo: np.ndarray, hi: np.ndarray, spacing: float,
                bump_scale=None) -> tuple[np.ndarray, np.ndarray]:
    """Regular grid of the terrain height over [lo, hi] (two triangles per cell).

    `bump_scale(xy) -> (N,)` in [0, 1] scales the short bumps (1 where None): an open field is
    smooth as well as empty.
    """
    xs = np.arange(lo[0], hi[0] + spacing, spacing)
    ys = np.arange(lo[1], hi[1] + spacing, spacing)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    scale = 1.0 if bump_scale is None else bump_scale(xy)
    v = np.column_stack([xy, terrain.ride.height(xy) + scale * terrain.bumps.height(xy)])
    nx, ny = len(xs), len(ys)
    i = np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]
    i = i.ravel()
    f = np.vstack([np.column_stack([i, i + ny, i + 1]), np.column_stack([i + 1, i + ny, i + ny + 1])])
    return v, f


class Scene:
    """A triangle mesh in one RaycastingScene, plus the objects' feature points."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, features: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray, degenerate_radius: float):
        o3d = _o3d()
        self.vertices, self.triangles = vertices, triangles
        self.features = features  # (K, 2) xy of object points: what makes registration well-posed
        self.lo, self.hi, self.degenerate_radius = lo, hi, degenerate_radius
        self._o3d = o3d
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                               o3d.core.Tensor(triangles.astype(np.uint32)))
        self._tree = cKDTree(features) if len(features) else None

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the first hit along unit `directions` (inf on a miss) and |cos incidence|."""
        rays = np.hstack([origins, directions]).astype(np.float32)
        out = self._rc.cast_rays(self._o3d.core.Tensor(rays))
        t = out["t_hit"].numpy().astype(np.float64)
        nrm = out["primitive_normals"].numpy().astype(np.float64)
        cos = np.abs(np.einsum("ij,ij->i", nrm, directions))
        return t, cos

    def degenerate(self, xy: np.ndarray) -> np.ndarray:
        """True where no object lies within `degenerate_radius` (only ground is seen)."""
        if self._tree is None:
            return np.ones(len(xy), bool)
        d, _ = self._tree.query(xy, k=1, distance_upper_bound=self.degenerate_radius)
        return ~np.isfinite(d)


def build_scene(params: SceneParams, terrain: Terrain, path_xy: np.ndarray,
                open_xy: np.ndarray | None, rng: np.random.Generator) -> Scene:
    """Mesh a scene around `path_xy` (dense samples of the path); no objects near `open_xy`."""
    tpl = _templates()
    lo = path_xy.min(0) - params.margin_m
    hi = path_xy.max(0) + params.margin_m
    path_tree = cKDTree(path_xy)
    open_tree = cKDTree(open_xy) if open_xy is not None and len(open_xy) else None

    def bump_scale(xy: np.ndarray) -> np.ndarray:
        # Bumps fade out over the outer half of the open radius: flat ground where nothing stands.
        r = params.open_radius_m
        return np.clip((open_tree.query(xy)[0] - 0.5 * r) / (0.5 * r), 0.0, 1.0)

    parts = MeshParts([], [])
    parts.add(*ground_mesh(terrain, lo, hi, params.ground_spacing_m, bump_scale if open_tree is not None else None))
    area_ha = float(np.prod(hi - lo)) / 1e4
    features: list[np.ndarray] = []

    def free(xy: np.ndarray, radius: float) -> np.ndarray:
        ok = path_tree.query(xy)[0] > params.clearance_m + radius
        if open_tree is not None:
            ok &= open_tree.query(xy)[0] > params.open_radius_m + radius
        return ok

    def sample(n: int, radius: np.ndarray) -> np.ndarray:
        xy = rng.uniform(lo, hi, (n, 2))
        keep = rng.random(n)  # drawn even without an open stretch: the stream does not depend on it
        ok = free(xy, radius)
        if open_tree is not None:
            # Thin the vegetation over a second open radius: a dense garden seen across the
            # field would make the open stretch well-posed again (docs/simulator.md, realism).
            r = params.open_radius_m
            ok &= keep < np.clip((open_tree.query(xy)[0] - r) / r, 0.0, 1.0)
        return xy, ok

    def place(tname: str, xy: np.ndarray, scale: np.ndarray, z0: np.ndarray, yaw=None) -> None:
        v0, f0 = tpl[tname]
        for k in range(len(xy)):
            v = v0 * scale[k]
            if yaw is not None:
                c, s = np.cos(yaw[k]), np.sin(yaw[k])
                v = v @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
            parts.add(v + np.array([xy[k, 0], xy[k, 1], z0[k]]), f0)

    # Trees: trunk cylinder sunk 0.3 m into the ground + a crown sphere.
    n = rng.poisson(params.trees_per_ha * area_ha)
    r_trunk, h_trunk = rng.uniform(0.12, 0.4, n), rng.uniform(2.5, 7.0, n)
    r_crown = rng.uniform(1.2, 3.0, n)
    xy, ok = sample(n, np.maximum(r_trunk, 0.5 * r_crown))
    xy, r_trunk, h_trunk, r_crown = xy[ok], r_trunk[ok], h_trunk[ok], r_crown[ok]
    zg = terrain.height(xy)
    place("cyl", xy, np.column_stack([r_trunk, r_trunk, h_trunk + 0.3]), zg - 0.3)
    place("sph", xy, np.column_stack([r_crown, r_crown, 0.8 * r_crown]), zg + h_trunk + 0.5 * r_crown)
    features.append(xy)
    # Bushes: squashed spheres half in the ground.
    n = rng.poisson(params.bushes_per_ha * area_ha)
    r = rng.uniform(0.4, 1.3, n)
    xy, ok = sample(n, r)
    xy, r = xy[ok], r[ok]
    place("sph", xy, np.column_stack([r, r * rng.uniform(0.7, 1.3, len(r)), 0.7 * r]), terrain.height(xy))
    features.append(xy)
    # Walls: thin boxes; every point along the wall keeps the clearance.
    walls = []
    for _ in range(params.walls * 20):
        if len(walls) == params.walls:
            break
        length, height = rng.uniform(4.0, 12.0), rng.uniform(1.5, 3.0)
        c, yaw = rng.uniform(lo, hi), rng.uniform(0, np.pi)
        pts = c + np.outer(np.linspace(-length / 2, length / 2, 13), [np.cos(yaw), np.sin(yaw)])
        if free(pts, 0.3).all():
            walls.append((c, length, height, yaw, pts))
    for c, length, height, yaw, pts in walls:
        zmin = terrain.height(pts).min()
        place("box", c[None], np.array([[length, 0.3, height + 0.5]]), np.array([zmin - 0.5]), np.array([yaw]))
        features.append(pts)
    # Kerbs: low boxes either side of straight parts of the path (garden paths).
    if params.kerbs:
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path_xy, axis=0), axis=1))]
        pick = np.unique(np.searchsorted(arc, np.arange(0.0, arc[-1], 2.0)))  # one kerb per 2 m of path
        pts = path_xy[pick]
        if len(pts) < 3:
            pts = np.zeros((0, 2))
        d = np.gradient(pts, axis=0) if len(pts) else np.zeros((0, 2))
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        nrm = np.column_stack([-d[:, 1], d[:, 0]])
        for side in (-1.0, 1.0):
            cand = pts + side * 1.8 * nrm
            keep = path_tree.query(cand)[0] > 1.6
            if open_tree is not None:
                keep &= open_tree.query(cand)[0] > params.open_radius_m
            cand, yaw = cand[keep], np.arctan2(d[keep, 1], d[keep, 0])
            place("box", cand, np.column_stack([np.full(len(cand), 1.8), np.full(len(cand), 0.15),
                                                np.full(len(cand), 0.35)]),
                  terrain.height(cand) - 0.2, yaw)
            features.append(cand)
    v, f = parts.arrays()
    feats = np.vstack(features) if features else np.zeros((0, 2))
    log.info("scene %s: %d triangles, %d trees/bushes/walls/kerb points, extent %.0f x %.0f m",
             params.kind, len(f), len(feats), *(hi - lo))
    return Scene(v, f, feats, lo, hi, params.degenerate_radius_m)
