"""Ray casting and shading of a :class:`~covio.synth.scene.Scene` (NumPy, no GPU).

Each pixel's ray ``X(t) = c + t * R K^-1 (u, v, 1)`` is intersected with the ground plane, the
wall segments, cylinders and spheres near the camera; the nearest hit wins. Because the ray
direction has unit camera-z component, ``t`` is the depth (z in the camera frame) of the hit.
Surfaces are Lambertian under a fixed sun, an ambient term and static street lamps, so a
surface point looks the same from every viewpoint up to distance fog and pixel noise.
"""

from __future__ import annotations

import numpy as np

from covio.synth.domains import MaterialConfig
from covio.synth.scene import Scene
from covio.synth.texture import box_coverage, fbm, value_noise

__all__ = ["render_view"]

MAX_RANGE_M = 220.0
NEAR_M = 0.05
SKY, GROUND, WALL, CYLINDER, SPHERE = 0, 1, 2, 3, 4


def _sun_direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    # Direction towards the sun in the world frame (y down, so "up" is -y).
    return np.array([np.cos(el) * np.sin(az), -np.sin(el), np.cos(el) * np.cos(az)])


def _visible(scene: Scene, position: np.ndarray, forward: np.ndarray) -> tuple[np.ndarray, ...]:
    """Indices of the walls, cylinders and spheres that may be seen from ``position``."""
    cx, cz = position[0], position[2]
    fx, fz = forward[0], forward[2]
    w = scene.walls
    if len(w):
        ahead = np.maximum(
            (w[:, 0] - cx) * fx + (w[:, 1] - cz) * fz, (w[:, 2] - cx) * fx + (w[:, 3] - cz) * fz
        )
        near = np.minimum(
            np.hypot(w[:, 0] - cx, w[:, 1] - cz), np.hypot(w[:, 2] - cx, w[:, 3] - cz)
        )
        walls = np.flatnonzero((ahead > -2.0) & (near < MAX_RANGE_M))
    else:
        walls = np.zeros(0, int)
    c = scene.cylinders
    if len(c):
        rel = (c[:, 0] - cx) * fx + (c[:, 1] - cz) * fz
        dist = np.hypot(c[:, 0] - cx, c[:, 1] - cz)
        cylinders = np.flatnonzero((rel > -c[:, 2] - 1.0) & (dist < MAX_RANGE_M))
    else:
        cylinders = np.zeros(0, int)
    s = scene.spheres
    if len(s):
        rel = (s[:, 0] - cx) * fx + (s[:, 2] - cz) * fz
        dist = np.hypot(s[:, 0] - cx, s[:, 2] - cz)
        spheres = np.flatnonzero((rel > -s[:, 3] - 1.0) & ((dist < MAX_RANGE_M) | (s[:, 3] > 50)))
    else:
        spheres = np.zeros(0, int)
    return walls, cylinders, spheres


def _bbox(
    corners_world: np.ndarray,
    R: np.ndarray,
    origin: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
) -> tuple[int, int, int, int] | None:
    """Pixel bounding box ``(v0, v1, u0, u1)`` of a convex set given by its corner points, or
    ``None`` when it lies entirely behind the camera. Corners behind the near plane make the
    box the whole image (only objects right beside the camera)."""
    cam = (corners_world - origin) @ R
    z = cam[:, 2]
    if np.all(z <= NEAR_M):
        return None
    if np.any(z <= NEAR_M):
        return 0, height, 0, width
    u = K[0, 0] * cam[:, 0] / z + K[0, 1] * cam[:, 1] / z + K[0, 2]
    v = K[1, 1] * cam[:, 1] / z + K[1, 2]
    u0, u1 = int(np.floor(u.min())) - 1, int(np.ceil(u.max())) + 2
    v0, v1 = int(np.floor(v.min())) - 1, int(np.ceil(v.max())) + 2
    u0, u1, v0, v1 = max(u0, 0), min(u1, width), max(v0, 0), min(v1, height)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def _wall_corners(w: np.ndarray, ground_y: float, R: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Corners of a wall quad, with the part behind the camera's near plane clipped off."""
    a = np.array([w[0], 0.0, w[1]])
    b = np.array([w[2], 0.0, w[3]])
    za = (a - origin) @ R[:, 2]
    zb = (b - origin) @ R[:, 2]
    margin = 2 * NEAR_M
    if za < margin <= zb:
        a = a + (b - a) * (margin - za) / (zb - za)
    elif zb < margin <= za:
        b = b + (a - b) * (margin - zb) / (za - zb)
    corners = []
    for p in (a, b):
        for y in (w[4], ground_y):
            corners.append([p[0], y, p[2]])
    return np.array(corners)


def _intersect(
    scene: Scene,
    origin: np.ndarray,
    R: np.ndarray,
    K: np.ndarray,
    rays: np.ndarray,
    walls: np.ndarray,
    cyls: np.ndarray,
    sphs: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit per pixel for rays ``(H, W, 3)``: ``t`` (inf for none), kind, primitive
    index and wall parameter, each ``(H, W)``. Each primitive is tested only on the pixels of its
    projected bounding box, like a z-buffer rasteriser with exact ray intersections."""
    height, width = rays.shape[:2]
    t_best = np.full((height, width), np.inf)
    kind = np.zeros((height, width), dtype=np.int8)
    index = np.full((height, width), -1, dtype=np.int64)
    wall_u = np.zeros((height, width))
    eps = 1e-4
    ox, oy, oz = origin
    ground_y = scene.ground_y

    dy_all = rays[..., 1]
    down = dy_all > 1e-9
    t_ground = np.where(down, (ground_y - oy) / np.where(down, dy_all, 1.0), np.inf)
    hit = (t_ground > eps) & (t_ground < 1e4)
    t_best[hit] = t_ground[hit]
    kind[hit] = GROUND

    def update(box: tuple[int, int, int, int], t: np.ndarray, which: int, i: int) -> np.ndarray:
        v0, v1, u0, u1 = box
        current = t_best[v0:v1, u0:u1]
        better = t < current
        current[better] = t[better]
        kind[v0:v1, u0:u1][better] = which
        index[v0:v1, u0:u1][better] = i
        return better

    for i in walls:
        w = scene.walls[i]
        box = _bbox(_wall_corners(w, ground_y, R, origin), R, origin, K, height, width)
        if box is None:
            continue
        v0, v1, u0, u1 = box
        d = rays[v0:v1, u0:u1]
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        ax, az = w[0] - ox, w[1] - oz
        ex, ez = w[2] - w[0], w[3] - w[1]
        den = dx * ez - dz * ex
        safe = np.where(np.abs(den) > 1e-12, den, 1e-12)
        t = (ax * ez - az * ex) / safe
        u = (ax * dz - az * dx) / safe
        y = oy + t * dy
        ok = (t > eps) & (u >= 0) & (u <= 1) & (y >= w[4]) & (y <= ground_y)
        better = update(box, np.where(ok, t, np.inf), WALL, int(i))
        wall_u[v0:v1, u0:u1][better] = u[better]

    for i in cyls:
        cx, cz, r, top = scene.cylinders[i]
        corners = np.array(
            [
                [cx + sx * r, y, cz + sz * r]
                for sx in (-1, 1)
                for sz in (-1, 1)
                for y in (top, ground_y)
            ]
        )
        box = _bbox(corners, R, origin, K, height, width)
        if box is None:
            continue
        v0, v1, u0, u1 = box
        d = rays[v0:v1, u0:u1]
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        qx, qz = cx - ox, cz - oz
        cc = qx * qx + qz * qz - r * r
        if cc <= 0:
            continue  # the camera is inside the cylinder
        a = np.maximum(dx * dx + dz * dz, 1e-12)
        b = -2.0 * (dx * qx + dz * qz)
        disc = b * b - 4 * a * cc
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        y = oy + t * dy
        ok = (disc >= 0) & (t > eps) & (y >= top) & (y <= ground_y)
        update(box, np.where(ok, t, np.inf), CYLINDER, int(i))

    for i in sphs:
        cx, cy, cz, r = scene.spheres[i]
        # Parts below the ground are hidden by it, so the box stops at the ground plane.
        bottom = min(cy + r, ground_y)
        corners = np.array(
            [
                [cx + sx * r, y, cz + sz * r]
                for sx in (-1, 1)
                for sz in (-1, 1)
                for y in (cy - r, bottom)
            ]
        )
        box = _bbox(corners, R, origin, K, height, width)
        if box is None:
            continue
        v0, v1, u0, u1 = box
        d = rays[v0:v1, u0:u1]
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        qx, qy, qz = cx - ox, cy - oy, cz - oz
        cc = qx * qx + qy * qy + qz * qz - r * r
        if cc <= 0:
            continue
        a = dx * dx + dy * dy + dz * dz
        b = -2.0 * (dx * qx + dy * qy + dz * qz)
        disc = b * b - 4 * a * cc
        t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
        ok = (disc >= 0) & (t > eps)
        update(box, np.where(ok, t, np.inf), SPHERE, int(i))
    return t_best, kind, index, wall_u


def _tiles(
    u: np.ndarray, v: np.ndarray, m: MaterialConfig, fp: np.ndarray, row_offset: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coverage of rectangular tiles (size ``pattern_size_m`` every ``pattern_period_m``) and
    the integer tile coordinates."""
    pu, pv = m.pattern_period_m
    su, sv = m.pattern_size_m
    row = np.floor(v / pv)
    if row_offset:
        u = u + 0.5 * pu * (row % 2)
    col = np.floor(u / pu)
    lu, lv = u - col * pu, v - row * pv
    cov_u = box_coverage(lu, (pu - su) / 2, (pu + su) / 2, fp) if su < pu else np.ones_like(lu)
    cov_v = box_coverage(lv, (pv - sv) / 2, (pv + sv) / 2, fp) if sv < pv else np.ones_like(lv)
    coverage = cov_u * cov_v
    # Fade patterns finer than a pixel to their mean coverage.
    fade = np.clip((min(pu, pv) / np.maximum(fp, 1e-6) - 2.0) / 2.0, 0.0, 1.0).astype(np.float32)
    mean = min(su / pu, 1.0) * min(sv / pv, 1.0)
    return mean + (coverage - mean) * fade, col, row


def _material(
    m: MaterialConfig,
    u: np.ndarray,
    v: np.ndarray,
    fp: np.ndarray,
    seed: np.ndarray | int,
    tint: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Albedo ``(N, 3)`` and emitted radiance ``(N, 3)`` of material ``m`` at surface
    coordinates ``(u, v)`` (m) with pixel footprint ``fp`` (m)."""
    seed_offset = np.asarray(seed, dtype=np.float64) % 1000.0
    uu, vv = u + 37.0 * seed_offset, v + 11.0 * seed_offset
    base_seed = 17
    n1 = fbm(uu, vv, scale_m=m.scale_m, octaves=m.octaves, seed=base_seed, footprint_m=fp)
    brightness = 1.0 + m.variation * (n1 - 0.5) * 2.0
    color = np.asarray(m.color, dtype=np.float32)
    albedo = np.broadcast_to(color, (u.size, 3)).copy()
    if m.color2 is not None:
        mix = value_noise(uu / (6 * m.scale_m), vv / (6 * m.scale_m), base_seed + 5)
        weight = np.clip((mix - 0.3) * 2.5, 0.0, 1.0)[:, None]
        albedo = (albedo + (np.asarray(m.color2, dtype=np.float32) - albedo) * weight).astype(
            np.float32
        )
    albedo *= brightness[:, None]
    emitted = np.zeros_like(albedo)
    if m.pattern != "none":
        cov, col, row = _tiles(u, v, m, fp, row_offset=m.pattern == "bricks")
        pattern = np.asarray(m.pattern_color, dtype=np.float32)
        if m.pattern == "windows":
            albedo = albedo + (pattern - albedo) * cov[:, None]
            if m.emissive_probability > 0:
                lit = (
                    value_noise(col + 0.5 + 101 * seed_offset, row + 0.5, 991)
                    < m.emissive_probability
                )
                emitted = (
                    np.asarray(m.emissive_color, dtype=np.float32) * (cov * lit)[:, None]
                ).astype(np.float32)
        else:
            albedo = pattern + (albedo - pattern) * cov[:, None]
    if tint is not None:
        albedo *= tint
    return np.clip(albedo, 0.0, 1.0), emitted


def _ground_albedo(scene: Scene, X: np.ndarray, fp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    road = scene.config.road
    s, d = scene.road_coordinates(X[:, 0], X[:, 2])
    dd = np.abs(d - scene.road_centre_d)
    half = road.width_m / 2
    kerb_out = half + road.kerb_width_m
    verge_out = kerb_out + road.verge_width_m
    albedo, _ = _material(road.asphalt, X[:, 0], X[:, 2], fp, 0, None)
    w_kerb = box_coverage(dd, half, kerb_out, fp) if road.kerb_width_m > 0 else np.zeros_like(dd)
    w_verge = (
        box_coverage(dd, kerb_out, verge_out, fp) if road.verge_width_m > 0 else np.zeros_like(dd)
    )
    w_terrain = box_coverage(dd, verge_out, 1e9, fp)
    if road.kerb is not None and road.kerb_width_m > 0:
        kerb, _ = _material(road.kerb, s, d, fp, 3, None)
        albedo += (kerb - albedo) * w_kerb[:, None]
    verge, _ = _material(road.verge, s, dd, fp, 5, None)
    albedo += (verge - albedo) * w_verge[:, None]
    terrain, _ = _material(road.terrain, X[:, 0], X[:, 2], fp, 7, None)
    albedo += (terrain - albedo) * w_terrain[:, None]
    marking = np.zeros_like(dd)
    signed = d - scene.road_centre_d
    if road.centre_line != "none":
        line = box_coverage(signed, -0.07, 0.07, fp)
        if road.centre_line == "dashed":
            line = line * box_coverage(np.mod(s, 9.0), 0.0, 3.0, fp)
        marking = np.maximum(marking, line)
    if road.edge_lines:
        marking = np.maximum(marking, box_coverage(dd, half - 0.35, half - 0.2, fp))
    wear = 0.75 + 0.25 * fbm(X[:, 0], X[:, 2], scale_m=0.3, octaves=2, seed=23, footprint_m=fp)
    paint = np.asarray(road.marking_color, dtype=np.float32) * wear[:, None]
    albedo += (paint - albedo) * marking[:, None]
    return np.clip(albedo, 0.0, 1.0), np.zeros_like(albedo)


def _sky(scene: Scene, d_unit: np.ndarray) -> np.ndarray:
    sky = scene.config.sky
    up = np.clip(-d_unit[:, 1], 0.0, 1.0)
    blend = np.sqrt(up)[:, None]
    horizon = np.asarray(sky.horizon_color, dtype=np.float32)
    color = horizon + (np.asarray(sky.zenith_color, dtype=np.float32) - horizon) * blend
    if sky.cloudiness > 0:
        h = np.maximum(up, 0.03)
        cu, cv = d_unit[:, 0] / h * 3.0, d_unit[:, 2] / h * 3.0
        clouds = fbm(cu, cv, scale_m=4.0, octaves=4, seed=31)
        amount = np.clip((clouds - (1.0 - sky.cloudiness)) * 3.0, 0.0, 1.0)[:, None]
        color = color + (np.asarray(sky.cloud_color, dtype=np.float32) - color) * amount
    light = scene.config.lighting
    if light.sun_intensity > 0:
        sun = _sun_direction(light.sun_azimuth_deg, light.sun_elevation_deg)
        glow = np.clip(d_unit @ sun, 0.0, 1.0) ** 200
        color = color + glow[:, None] * np.asarray(light.sun_color, dtype=np.float32) * 2.0
    return color.astype(np.float32)


def render_view(
    scene: Scene,
    T_world_cam: np.ndarray,
    intrinsics: np.ndarray,
    height: int,
    width: int,
    noise_rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one view: RGB ``(H, W, 3)`` uint8 and depth ``(H, W)`` float32 metres (0: sky)."""
    R = T_world_cam[:3, :3]
    origin = T_world_cam[:3, 3]
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], -1)
    rays_cam = pix @ np.linalg.inv(intrinsics).T
    rays = rays_cam @ R.T
    walls, cyls, sphs = _visible(scene, origin, R[:, 2])
    t2, kind2, index2, wall_u2 = _intersect(
        scene, origin, R, intrinsics, rays.reshape(height, width, 3), walls, cyls, sphs
    )
    n = rays.shape[0]
    t, kind, index, wall_u = t2.ravel(), kind2.ravel(), index2.ravel(), wall_u2.ravel()

    ray_len = np.linalg.norm(rays, axis=1)
    d_unit = rays / ray_len[:, None]
    radiance = np.zeros((n, 3), dtype=np.float32)
    sky_mask = kind == SKY
    radiance[sky_mask] = _sky(scene, d_unit[sky_mask])

    light = scene.config.lighting
    sun = _sun_direction(light.sun_azimuth_deg, light.sun_elevation_deg)
    focal = float(intrinsics[0, 0])
    hit = ~sky_mask
    X = origin + rays * np.where(hit, t, 0.0)[:, None]
    normal = np.zeros((n, 3))
    albedo = np.zeros((n, 3), dtype=np.float32)
    emitted = np.zeros((n, 3), dtype=np.float32)

    for group in (GROUND, WALL, CYLINDER, SPHERE):
        sel = np.flatnonzero(kind == group)
        if sel.size == 0:
            continue
        Xs = X[sel]
        if group == GROUND:
            nrm = np.tile([0.0, -1.0, 0.0], (sel.size, 1))
        elif group == WALL:
            w = scene.walls[index[sel]]
            e = np.stack([w[:, 2] - w[:, 0], w[:, 3] - w[:, 1]], -1)
            nrm = np.stack([e[:, 1], np.zeros(sel.size), -e[:, 0]], -1)
        elif group == CYLINDER:
            c = scene.cylinders[index[sel]]
            nrm = np.stack([Xs[:, 0] - c[:, 0], np.zeros(sel.size), Xs[:, 2] - c[:, 1]], -1)
        else:
            sp = scene.spheres[index[sel]]
            nrm = Xs - sp[:, :3]
        nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
        facing = np.sum(nrm * d_unit[sel], axis=1)
        nrm[facing > 0] *= -1.0
        normal[sel] = nrm
        cos_view = np.maximum(np.abs(facing), 0.15)
        fp = (t[sel] * ray_len[sel] / focal / cos_view).astype(np.float32)
        if group == GROUND:
            albedo[sel], emitted[sel] = _ground_albedo(scene, Xs, fp)
            continue
        if group == WALL:
            mats, tints, seeds = scene.wall_material, scene.wall_tint, scene.wall_seed
            w = scene.walls[index[sel]]
            seg_len = np.hypot(w[:, 2] - w[:, 0], w[:, 3] - w[:, 1])
            cu = w[:, 5] + wall_u[sel] * seg_len
            cv = scene.ground_y - Xs[:, 1]
        elif group == CYLINDER:
            mats, tints, seeds = scene.cylinder_material, scene.cylinder_tint, scene.cylinder_seed
            c = scene.cylinders[index[sel]]
            cu = np.arctan2(Xs[:, 0] - c[:, 0], Xs[:, 2] - c[:, 1]) * c[:, 2]
            cv = (scene.ground_y - Xs[:, 1]) * 0.25  # stretched vertically, like bark
        else:
            mats, tints, seeds = scene.sphere_material, scene.sphere_tint, scene.sphere_seed
            cu = Xs[:, 0] + 0.6 * Xs[:, 1]
            cv = Xs[:, 2] - 0.8 * Xs[:, 1]
        prim = index[sel]
        for m in np.unique(mats[prim]):
            sub = np.flatnonzero(mats[prim] == m)
            a_, e_ = _material(
                scene.materials[int(m)],
                cu[sub],
                cv[sub],
                fp[sub],
                seeds[prim[sub]],
                tints[prim[sub]],
            )
            albedo[sel[sub]] = a_
            emitted[sel[sub]] = e_

    if hit.any():
        Xh, nh = X[hit], normal[hit]
        irradiance = np.broadcast_to(
            light.ambient * np.asarray(light.ambient_color, dtype=np.float32), (Xh.shape[0], 3)
        ).copy()
        if light.sun_intensity > 0:
            lambert = np.clip(nh @ sun, 0.0, None)[:, None]
            irradiance += (light.sun_intensity * lambert * np.asarray(light.sun_color)).astype(
                np.float32
            )
        poles = scene.config.poles
        if len(scene.lamps) and poles.lamp_intensity > 0:
            near = np.flatnonzero(
                np.hypot(scene.lamps[:, 0] - origin[0], scene.lamps[:, 2] - origin[2]) < 120
            )
            lamp_color = np.asarray(poles.lamp_color, dtype=np.float32)
            for L in scene.lamps[near]:
                to_lamp = L - Xh
                dist2 = np.sum(to_lamp * to_lamp, axis=1)
                cosine = np.clip(np.sum(to_lamp * nh, axis=1) / np.sqrt(dist2), 0.0, None)
                irradiance += (poles.lamp_intensity * cosine / (dist2 + 1.0))[:, None] * lamp_color
        shaded = albedo[hit] * irradiance + emitted[hit]
        dist = t[hit] * ray_len[hit]
        fog = (1.0 - np.exp(-dist / light.fog_distance_m)).astype(np.float32)[:, None]
        shaded = shaded + (np.asarray(light.fog_color, dtype=np.float32) - shaded) * fog
        radiance[hit] = shaded

    exposed = np.clip(radiance * light.exposure, 0.0, 1.0) ** (1 / 2.2) * 255.0
    if noise_rng is not None and scene.config.noise.image_std > 0:
        exposed += noise_rng.normal(0.0, scene.config.noise.image_std, exposed.shape).astype(
            np.float32
        )
    image = np.clip(np.round(exposed), 0, 255).astype(np.uint8).reshape(height, width, 3)
    depth = np.where(hit, t, 0.0).astype(np.float32).reshape(height, width)
    return image, depth
