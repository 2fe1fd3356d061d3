"""Scene generation: the static world along a drive, as arrays of simple primitives.

Every object is placed in road coordinates ``(s, d)``: arc length ``s`` along the vehicle's path
and signed lateral offset ``d`` (metres, positive to the right, the road centre at
``d = -lane_offset``). Primitives are vertical wall segments (building facades, building ends,
fences), vertical cylinders (poles, tree trunks) and spheres (tree crowns, boulders, distant
hills). The ground is the plane ``y = ground_y``; its texture (road, markings, kerb, verge,
terrain) is a function of ``(s, d)`` computed at render time.
"""

from __future__ import annotations

import itertools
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
    # Where each primitive belongs: the arc length range (m) it was placed along (None: far
    # away, e.g. hills) and its object (a building's walls, a tree's trunk and crown).
    place_s: list[tuple[float, float] | None] = field(default_factory=list)
    group: list[int] = field(default_factory=list)

    def add(
        self,
        params: list[float] | np.ndarray,
        material: int,
        tint: np.ndarray,
        seed: int,
        *,
        place_s: tuple[float, float] | None = None,
        group: int = -1,
    ) -> None:
        self.params.append(np.asarray(params, dtype=np.float64))
        self.material.append(material)
        self.tint.append(tint)
        self.seed.append(seed)
        self.place_s.append(place_s)
        self.group.append(group)

    def drop_groups(self, groups: set[int]) -> None:
        """Remove every primitive of these objects."""
        keep = [i for i, g in enumerate(self.group) if g not in groups]
        for name in ("material", "tint", "seed", "params", "place_s", "group"):
            values = getattr(self, name)
            setattr(self, name, [values[i] for i in keep])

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


def _objects_on_other_road_parts(
    walls: Primitives,
    cylinders: Primitives,
    spheres: Primitives,
    lookup_s: np.ndarray,
    lookup_xz: np.ndarray,
    lookup_theta: np.ndarray,
    centre_d: float,
    half_road_m: float,
) -> set[int]:
    """The objects whose footprint reaches onto the road nearer than to the road beside which
    they were placed: a footprint point ``q`` placed at arc length ``s`` is ``D`` from the road
    centre there; it is on another part of the road if some centre point is nearer than
    ``min(D, half_road + radius + 0.3 m)``. Where the road never comes back near itself (radius
    of curvature above every setback, as in the domains' own drives), nothing is removed."""
    centre = lookup_xz + centre_d * np.stack([np.cos(lookup_theta), -np.sin(lookup_theta)], -1)
    tree = cKDTree(centre)
    points: list[np.ndarray] = []
    own_s: list[np.ndarray] = []
    radius: list[np.ndarray] = []
    group: list[np.ndarray] = []
    for kind, footprint in ((walls, "wall"), (cylinders, "cylinder"), (spheres, "sphere")):
        for params, place, g in zip(kind.params, kind.place_s, kind.group, strict=True):
            if place is None:
                continue
            if footprint == "wall":  # a point every 0.5 m along the wall
                a, b = params[0:2], params[2:4]
                n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.5)) + 1)
                u = np.linspace(0.0, 1.0, n)[:, None]
                points.append(a + u * (b - a))
                own_s.append(place[0] + u[:, 0] * (place[1] - place[0]))
                radius.append(np.zeros(n))
            else:
                cylinder = footprint == "cylinder"
                cx, cz = (params[0], params[1]) if cylinder else (params[0], params[2])
                r = params[2] if cylinder else params[3]
                points.append(np.array([[cx, cz]]))
                own_s.append(np.array([place[0]]))
                radius.append(np.array([r]))
            group.append(np.full(points[-1].shape[0], g))
    if not points:
        return set()
    q = np.concatenate(points)
    s = np.concatenate(own_s)
    own = np.stack([np.interp(s, lookup_s, centre[:, 0]), np.interp(s, lookup_s, centre[:, 1])], -1)
    own_distance = np.linalg.norm(q - own, axis=-1)
    nearest, _ = tree.query(q)
    clearance = np.minimum(own_distance, half_road_m + np.concatenate(radius) + 0.3)
    return {int(g) for g in np.concatenate(group)[nearest < clearance - 0.05]}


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
    groups = itertools.count()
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
                building = next(groups)
                for p, q, place in ((a, e, (s, s + seg)), (a, a2, (s, s)), (e, e2, (s + seg,) * 2)):
                    walls.add(
                        [p[0], p[1], q[0], q[1], top, u0],
                        building_mats[k],
                        t,
                        seed,
                        place_s=place,
                        group=building,
                    )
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
                    place_s=(s, s + seg),
                    group=next(groups),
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
                tree, place = next(groups), (float(s), float(s))
                cylinders.add(
                    [c[0], c[1], rng.uniform(*tr.trunk_radius_m), ground_y - trunk_h - 0.5 * crown],
                    bark,
                    tint(materials[bark]),
                    int(rng.integers(1 << 30)),
                    place_s=place,
                    group=tree,
                )
                spheres.add(
                    [c[0], ground_y - trunk_h - 0.8 * crown, c[1], crown],
                    foliage,
                    tint(materials[foliage]),
                    int(rng.integers(1 << 30)),
                    place_s=place,
                    group=tree,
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
                    place_s=(s, s),
                    group=next(groups),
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
                    place_s=(float(s), float(s)),
                    group=next(groups),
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

    # Where the road comes back near itself (sharp turns, U-turns), objects placed beside one
    # part of it can stand on another: those objects go.
    on_road = _objects_on_other_road_parts(
        walls, cylinders, spheres, lookup_s, lookup_xz, lookup_theta, centre_d, half_road
    )
    for kind in (walls, cylinders, spheres):
        kind.drop_groups(on_road)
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
