"""Scene generation: the static world along a drive, as arrays of simple primitives.

Every object is placed in road coordinates ``(s, d)``: arc length ``s`` along the vehicle's path
and signed lateral offset ``d`` (metres, positive to the right, the road centre at
``d = -lane_offset``). Primitives are vertical wall segments (building facades, building ends,
fences), vertical cylinders (poles, tree trunks) and spheres (tree crowns, boulders, distant
hills). The ground is the plane ``y = ground_y``; its texture (road, markings, kerb, verge,
terrain) is a function of ``(s, d)`` computed at render time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from covio.synth.domains import DomainConfig, MaterialConfig
from covio.synth.trajectory import Drive

__all__ = ["Scene", "build_scene"]

LOOKUP_STEP_M = 0.25
BEHIND_M = 40.0


@dataclass
class Primitives:
    """A batch of primitives of one kind, all fields ``(N, ...)`` arrays."""

    material: list[int] = field(default_factory=list)
    tint: list[np.ndarray] = field(default_factory=list)
    seed: list[int] = field(default_factory=list)
    params: list[np.ndarray] = field(default_factory=list)

    def add(
        self, params: list[float] | np.ndarray, material: int, tint: np.ndarray, seed: int
    ) -> None:
        self.params.append(np.asarray(params, dtype=np.float64))
        self.material.append(material)
        self.tint.append(tint)
        self.seed.append(seed)

    def arrays(self, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self.params:
            return np.zeros((0, width)), np.zeros(0, int), np.zeros((0, 3)), np.zeros(0, int)
        return (
            np.stack(self.params),
            np.array(self.material),
            np.stack(self.tint).astype(np.float32),
            np.array(self.seed),
        )


@dataclass
class Scene:
    """The static world of one drive. Parameter columns:

    * ``walls``: ax, az, bx, bz, top_y, u0 (texture offset along the wall, m)
    * ``cylinders``: cx, cz, radius, top_y
    * ``spheres``: cx, cy, cz, radius
    * ``lamps``: x, y, z (point lights of street lamps)
    """

    config: DomainConfig
    ground_y: float
    road_centre_d: float
    lookup_s: np.ndarray
    lookup_xz: np.ndarray
    lookup_theta: np.ndarray
    lookup_tree: cKDTree
    materials: list[MaterialConfig]
    walls: np.ndarray
    wall_material: np.ndarray
    wall_tint: np.ndarray
    wall_seed: np.ndarray
    cylinders: np.ndarray
    cylinder_material: np.ndarray
    cylinder_tint: np.ndarray
    cylinder_seed: np.ndarray
    spheres: np.ndarray
    sphere_material: np.ndarray
    sphere_tint: np.ndarray
    sphere_seed: np.ndarray
    lamps: np.ndarray

    def road_coordinates(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``s`` and lateral offset ``d`` (m) of ground points ``(x, z)``."""
        _, k = self.lookup_tree.query(np.stack([x, z], -1))
        px, pz = self.lookup_xz[k, 0], self.lookup_xz[k, 1]
        theta = self.lookup_theta[k]
        dx, dz = x - px, z - pz
        s = self.lookup_s[k] + dx * np.sin(theta) + dz * np.cos(theta)
        d = dx * np.cos(theta) - dz * np.sin(theta)
        return s, d


def _path_lookup(drive: Drive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    step = max(1, round(LOOKUP_STEP_M / (drive.path_s[1] - drive.path_s[0])))
    s = drive.path_s[::step]
    xz = drive.path_xz[::step]
    theta = drive.path_theta[::step]
    # Extend straight behind the start, so that the scene behind the first frame exists too.
    back = np.arange(-BEHIND_M, 0.0, LOOKUP_STEP_M)
    s = np.concatenate([back, s])
    xz = np.concatenate([np.stack([np.zeros_like(back), back], -1), xz])
    theta = np.concatenate([np.zeros_like(back), theta])
    return s, xz, theta


def build_scene(config: DomainConfig, drive: Drive, rng: np.random.Generator) -> Scene:
    """Place every object of the domain along the drive."""
    lookup_s, lookup_xz, lookup_theta = _path_lookup(drive)
    length = float(lookup_s[-1])

    def point(s: float, d: float) -> np.ndarray:
        x = np.interp(s, lookup_s, lookup_xz[:, 0])
        z = np.interp(s, lookup_s, lookup_xz[:, 1])
        th = np.interp(s, lookup_s, lookup_theta)
        return np.array([x + d * np.cos(th), z - d * np.sin(th)])

    road = config.road
    ground_y = config.camera.height_m
    centre_d = -road.lane_offset_m
    half_road = road.width_m / 2
    materials: list[MaterialConfig] = []

    def material_index(m: MaterialConfig | None) -> int:
        if m is None:
            m = MaterialConfig(color=(0.5, 0.5, 0.5))
        materials.append(m)
        return len(materials) - 1

    def tint(m: MaterialConfig) -> np.ndarray:
        # Mostly a brightness change, with a little chroma so that objects differ.
        gain = 1.0 + rng.normal(0.0, m.tint_jitter)
        return np.clip(gain * (1.0 + rng.normal(0.0, m.tint_jitter / 4, 3)), 0.4, 1.6)

    walls, cylinders, spheres = Primitives(), Primitives(), Primitives()
    lamps: list[np.ndarray] = []
    start = -BEHIND_M + 5.0

    b = config.buildings
    if b.enabled and b.materials:
        building_mats = [material_index(m) for m in b.materials]
        for side in (-1.0, 1.0):
            s = start
            while s < length:
                if rng.random() < b.gap_probability:
                    s += rng.uniform(*b.gap_m)
                    continue
                seg = rng.uniform(*b.length_m)
                setback = rng.uniform(*b.setback_m)
                top = ground_y - rng.uniform(*b.height_m)
                k = int(rng.integers(len(building_mats)))
                mat = materials[building_mats[k]]
                t = tint(mat)
                seed = int(rng.integers(1 << 30))
                a, e = (
                    point(s, centre_d + side * setback),
                    point(s + seg, centre_d + side * setback),
                )
                a2 = point(s, centre_d + side * (setback + b.depth_m))
                e2 = point(s + seg, centre_d + side * (setback + b.depth_m))
                u0 = rng.uniform(0, 50)
                for p, q in ((a, e), (a, a2), (e, e2)):
                    walls.add([p[0], p[1], q[0], q[1], top, u0], building_mats[k], t, seed)
                s += seg

    w = config.walls
    if w.enabled:
        mat_i = material_index(w.material)
        for side in (-1.0, 1.0):
            s = start
            while s < length:
                seg = rng.uniform(*w.length_m)
                if rng.random() < w.gap_probability:
                    s += seg
                    continue
                setback = rng.uniform(*w.setback_m)
                a, e = (
                    point(s, centre_d + side * setback),
                    point(s + seg, centre_d + side * setback),
                )
                top = ground_y - rng.uniform(*w.height_m)
                walls.add(
                    [a[0], a[1], e[0], e[1], top, rng.uniform(0, 50)],
                    mat_i,
                    tint(materials[mat_i]),
                    int(rng.integers(1 << 30)),
                )
                s += seg

    tr = config.trees
    if tr.per_100m > 0:
        bark, foliage = material_index(tr.bark), material_index(tr.foliage)
        for side in (-1.0, 1.0):
            count = rng.poisson(tr.per_100m * (length - start) / 100.0)
            for s in np.sort(rng.uniform(start, length, count)):
                setback = rng.uniform(*tr.setback_m)
                crown = rng.uniform(*tr.crown_radius_m)
                trunk_h = rng.uniform(*tr.trunk_height_m)
                if setback - crown < half_road + 0.5:
                    trunk_h = max(trunk_h, 4.0)  # crowns over the road stay above the traffic
                c = point(float(s), centre_d + side * setback)
                cylinders.add(
                    [c[0], c[1], rng.uniform(*tr.trunk_radius_m), ground_y - trunk_h - 0.5 * crown],
                    bark,
                    tint(materials[bark]),
                    int(rng.integers(1 << 30)),
                )
                spheres.add(
                    [c[0], ground_y - trunk_h - 0.8 * crown, c[1], crown],
                    foliage,
                    tint(materials[foliage]),
                    int(rng.integers(1 << 30)),
                )

    poles = config.poles
    if poles.spacing_m > 0:
        pole_mat = material_index(poles.material)
        for side in (-1.0, 1.0):
            s = start + rng.uniform(0, poles.spacing_m)
            while s < length:
                offset = half_road + poles.offset_m
                c = point(s, centre_d + side * offset)
                cylinders.add(
                    [c[0], c[1], poles.radius_m, ground_y - poles.height_m],
                    pole_mat,
                    tint(materials[pole_mat]),
                    int(rng.integers(1 << 30)),
                )
                if poles.lamp_intensity > 0:
                    lamp = point(s, centre_d + side * (offset - 1.2))
                    lamps.append(np.array([lamp[0], ground_y - poles.height_m + 0.3, lamp[1]]))
                s += poles.spacing_m * rng.uniform(0.9, 1.1)

    bo = config.boulders
    if bo.per_100m > 0:
        rock = material_index(bo.material)
        for side in (-1.0, 1.0):
            count = rng.poisson(bo.per_100m * (length - start) / 100.0)
            for s in rng.uniform(start, length, count):
                r = rng.uniform(*bo.radius_m)
                setback = max(rng.uniform(*bo.setback_m), half_road + r + 0.5)
                c = point(float(s), centre_d + side * setback)
                spheres.add(
                    [c[0], ground_y + 0.35 * r, c[1], r],
                    rock,
                    tint(materials[rock]),
                    int(rng.integers(1 << 30)),
                )

    hi = config.hills
    if hi.count > 0:
        hill = material_index(hi.material)
        for _ in range(hi.count):
            angle = rng.uniform(-np.pi / 2, np.pi / 2)
            dist = rng.uniform(*hi.distance_m)
            r = rng.uniform(*hi.radius_m)
            spheres.add(
                [dist * np.sin(angle), ground_y + 0.75 * r, dist * np.cos(angle), r],
                hill,
                tint(materials[hill]),
                int(rng.integers(1 << 30)),
            )

    wall_arr, wall_mat, wall_tint, wall_seed = walls.arrays(6)
    cyl_arr, cyl_mat, cyl_tint, cyl_seed = cylinders.arrays(4)
    sph_arr, sph_mat, sph_tint, sph_seed = spheres.arrays(4)
    return Scene(
        config=config,
        ground_y=ground_y,
        road_centre_d=centre_d,
        lookup_s=lookup_s,
        lookup_xz=lookup_xz,
        lookup_theta=lookup_theta,
        lookup_tree=cKDTree(lookup_xz),
        materials=materials,
        walls=wall_arr,
        wall_material=wall_mat,
        wall_tint=wall_tint,
        wall_seed=wall_seed,
        cylinders=cyl_arr,
        cylinder_material=cyl_mat,
        cylinder_tint=cyl_tint,
        cylinder_seed=cyl_seed,
        spheres=sph_arr,
        sphere_material=sph_mat,
        sphere_tint=sph_tint,
        sphere_seed=sph_seed,
        lamps=np.array(lamps).reshape(-1, 3),
    )
