"""Drive presets: each drives every domain within its stated speeds and turns, with an IMU that
matches the poses, and the domains' own drives are unchanged by them."""

from __future__ import annotations

import numpy as np
import pytest

from covio.data import DataError
from covio.errors import OptionError
from covio.specs import open_sequences, parse_synthetic_spec
from covio.synth import (
    SyntheticSequence,
    apply_drive,
    list_domains,
    list_drives,
    load_domain,
    load_drive,
)
from covio.synth import scene as scene_module
from covio.synth.drives import DrivePreset
from covio.synth.trajectory import make_drive

DRIVES = ("city", "highway", "intersection", "stop_and_go", "u_turn")


def quiet(domain: str, drive: str | None):
    """The domain without sensor noise, driven as ``drive``."""
    cfg = load_domain(domain)
    cfg = cfg.model_copy(
        update={
            "noise": cfg.noise.model_copy(
                update={"gyro_std_radps": 0.0, "accel_std_mps2": 0.0, "speed_std_mps": 0.0}
            )
        }
    )
    return cfg if drive is None else apply_drive(cfg, drive)


def steps_m(seq: SyntheticSequence) -> np.ndarray:
    return np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1)


def heading_deg(seq: SyntheticSequence) -> np.ndarray:
    return np.degrees(np.unwrap(np.arctan2(seq.poses[:, 0, 2], seq.poses[:, 2, 2])))


def test_the_built_in_drives_load_and_name_themselves() -> None:
    assert set(DRIVES) <= set(list_drives())
    for name in list_drives():
        preset = load_drive(name)
        assert preset.name == name and preset.description


def test_a_bad_preset_names_its_file_and_field(tmp_path) -> None:
    path = tmp_path / "fast.yaml"
    path.write_text("name: fast\ntrajectory: {cruise_speed_mps: -3}\n")
    with pytest.raises(ValueError, match=r"fast\.yaml.*\n(.|\n)*cruise_speed_mps"):
        load_drive(path)
    path.write_text("name: fast\ntrajectory: {top_speed: 3}\n")
    with pytest.raises(ValueError, match="top_speed"):
        load_drive(path)
    with pytest.raises(ValueError, match="unknown drive 'rally'; built-in: city, highway"):
        load_drive("rally")


def test_a_preset_replaces_only_the_fields_it_names() -> None:
    forest = load_domain("forest_road")
    driven = apply_drive(forest, DrivePreset(name="slow", trajectory={"cruise_speed_mps": 2.0}))
    assert driven.trajectory.cruise_speed_mps == 2.0
    assert driven.trajectory.max_curvature_per_m == forest.trajectory.max_curvature_per_m
    assert driven.road == forest.road and driven.name == "forest_road"


@pytest.mark.parametrize(
    ("drive", "low", "high"),
    [("stop_and_go", 0.0, 0.3), ("city", 0.45, 1.55), ("highway", 1.9, 3.6)],
)
def test_speed_presets_move_within_their_range_per_frame(drive: str, low: float, high: float):
    seq = SyntheticSequence("snowy_road", frames=300, height=8, width=16, seed=3, drive=drive)
    step = steps_m(seq)
    assert step.max() <= high, step.max()
    # The speeds it aims for (between stops) spread over the range, not around one value.
    targets = seq.drive.speed_values_mps[seq.drive.speed_values_mps > 0] / 10.0  # m per frame
    assert targets.min() >= low and targets.max() <= high, (targets.min(), targets.max())
    assert np.ptp(targets) > 0.4 * (high - low)
    if drive == "stop_and_go":
        assert np.mean(step < 1e-3) > 0.05  # it stops
    if drive == "highway":
        assert step.min() > 1.9  # never stops


@pytest.mark.parametrize("domain", ["forest_road", "sunny_city"])
def test_intersections_turn_90_degrees_at_4_to_10_m_and_slow_down(domain: str) -> None:
    seq = SyntheticSequence(domain, frames=400, height=8, width=16, seed=5, drive="intersection")
    heading = heading_deg(seq)
    # Every turn is a quarter turn and the heading keeps to 0 or ±90 degrees between them.
    assert np.abs(heading).max() == pytest.approx(90.0, abs=0.5)
    settled = heading[np.r_[False, np.abs(np.diff(heading)) < 1e-3]]
    assert np.all(np.min(np.abs(settled[:, None] - [-90.0, 0.0, 90.0]), axis=1) < 0.5)
    turning = np.abs(seq.drive.path_kappa) > 0.05
    radius = 1.0 / np.abs(seq.drive.path_kappa).max()
    assert 3.9 < radius < 10.1 and turning.any()
    # Lateral acceleration stays within the preset's 2 m/s² (the speed is slowed for turns).
    t = np.arange(0.0, seq.drive.duration_s, 0.01)
    v, _ = seq.drive.speed(t)
    _, omega, _ = seq.drive.imu_truth(t)
    assert np.max(np.abs(omega[:, 1]) * v) < 2.0 * 1.05
    step = steps_m(seq)
    yaw_step = np.abs(np.diff(heading))
    assert yaw_step.max() > 3.0  # degrees per frame: the sharp turns of city streets
    assert step[yaw_step > 2.0].max() < 0.5 < step.max()


def test_u_turns_turn_back_and_nothing_stands_on_the_road() -> None:
    seq = SyntheticSequence("sunny_city", frames=500, height=8, width=16, seed=2, drive="u_turn")
    heading = heading_deg(seq)
    assert np.abs(heading).max() == pytest.approx(180.0, abs=0.5)
    scene = seq.scene
    road = seq.config.road
    centre = scene.lookup_xz + scene.road_centre_d * np.stack(
        [np.cos(scene.lookup_theta), -np.sin(scene.lookup_theta)], -1
    )
    # No trunk or pole stands on the road surface anywhere along the drive.
    trunks = scene.cylinders
    distance = np.min(np.linalg.norm(trunks[:, None, :2] - centre[None], axis=-1), axis=1)
    assert np.all(distance > road.width_m / 2 + trunks[:, 2] - 0.05)


@pytest.mark.parametrize("domain", list_domains())
def test_the_domains_own_drives_lose_no_object(domain: str, monkeypatch) -> None:
    """Objects are removed only where the road comes back near itself, which the domains' own
    drives never do: the scene is the same with the removal switched off."""
    cfg = load_domain(domain)
    for seed in (0, 1, 2):
        drive = make_drive(cfg, 60.0, np.random.default_rng([seed, 0]))
        kept = scene_module.build_scene(cfg, drive, np.random.default_rng([seed, 1]))
        with monkeypatch.context() as patch:
            patch.setattr(scene_module, "_objects_on_other_road_parts", lambda *a: set())
            everything = scene_module.build_scene(cfg, drive, np.random.default_rng([seed, 1]))
        for kind in ("walls", "cylinders", "spheres"):
            np.testing.assert_array_equal(getattr(kept, kind), getattr(everything, kind))


def test_sharp_turns_remove_the_objects_on_the_road_they_come_back_to(monkeypatch) -> None:
    cfg = apply_drive(load_domain("forest_road"), "u_turn")
    drive = make_drive(cfg, 60.0, np.random.default_rng([4, 0]))
    kept = scene_module.build_scene(cfg, drive, np.random.default_rng([4, 1]))
    monkeypatch.setattr(scene_module, "_objects_on_other_road_parts", lambda *a: set())
    everything = scene_module.build_scene(cfg, drive, np.random.default_rng([4, 1]))
    assert 0 < len(kept.cylinders) < len(everything.cylinders)


@pytest.mark.parametrize("drive", DRIVES)
def test_gyro_and_accelerometer_match_the_poses(drive: str) -> None:
    seq = SyntheticSequence(quiet("night_city", drive), frames=300, height=8, width=16, seed=6)
    # Mid-cell times of the 2 ms grid: the curve-limited drives' pitch rate steps between cells.
    t = (np.round(np.linspace(1.0, seq.drive.duration_s - 1.0, 200) / 0.002) + 0.5) * 0.002
    h = 1e-4
    R_minus = seq.drive.poses(t - h)[:, :3, :3]
    R_plus = seq.drive.poses(t + h)[:, :3, :3]
    dR = np.swapaxes(R_minus, 1, 2) @ R_plus
    omega_fd = np.stack(
        [dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], -1
    ) / (4 * h)
    _, omega, force = seq.drive.imu_truth(t)
    # The heading is linear within each 5 cm cell of the path: a difference that straddles a
    # cell's end in a sharp turn mixes two rates (within the gyro's 2e-3 rad/s noise).
    np.testing.assert_allclose(omega, omega_fd, rtol=2e-3, atol=2e-3)
    assert np.quantile(np.abs(omega - omega_fd).max(axis=1), 0.95) < 2e-4
    p = lambda tt: seq.drive.poses(tt)[:, :3, 3]  # noqa: E731
    h = 0.05  # positions are linear within each 5 cm cell: average over several
    accel_fd = (p(t + h) - 2 * p(t) + p(t - h)) / h**2
    R = seq.drive.poses(t)[:, :3, :3]
    expected = np.einsum("nji,nj->ni", R, accel_fd - np.array([0.0, 9.81, 0.0]))
    # Within 0.06 m/s² (the accelerometer's noise is 0.05) at 95 % of the times: the
    # curve-limited drives' acceleration changes at once where the speed limit starts to act,
    # which a finite difference smears.
    error = np.abs(force - expected).max(axis=1)
    assert np.quantile(error, 0.95) < 0.06, np.quantile(error, 0.95)


def test_braking_pitches_the_nose_down_by_the_preset_rate() -> None:
    cfg = quiet("desert_road", "stop_and_go")
    flat = cfg.model_copy(
        update={"trajectory": cfg.trajectory.model_copy(update={"braking_pitch_deg_per_mps2": 0})}
    )
    pitching = SyntheticSequence(cfg, frames=200, height=8, width=16, seed=1).drive
    level = SyntheticSequence(flat, frames=200, height=8, width=16, seed=1).drive
    t = np.linspace(0.5, 19.0, 300)
    pitch_a, _, rate_a, _ = pitching._wobble(t)
    pitch_b, *_ = level._wobble(t)
    _, accel = pitching.speed(t)
    assert np.abs(accel).max() > 0.5
    np.testing.assert_allclose(pitch_a - pitch_b, np.deg2rad(0.5) * accel, atol=1e-12)
    # The pitch rate is the derivative of that pitch (checked by a finite difference).
    h = 1e-4
    fd = (pitching._wobble(t + h)[0] - pitching._wobble(t - h)[0]) / (2 * h)
    np.testing.assert_allclose(rate_a, fd, atol=1e-5)


def test_synth_specs_carry_the_drive_and_name_it() -> None:
    spec = parse_synthetic_spec("synth:forest_road:drive=intersection:seed=3:frames=20")
    assert (spec.domain, spec.drive, spec.seed) == ("forest_road", "intersection", 3)
    assert spec.frames == 20
    assert spec.name == "forest_road_intersection_s3"
    assert parse_synthetic_spec(spec.spec()) == spec
    assert parse_synthetic_spec("synth:forest_road:seed=3").spec() == (
        "synth:forest_road:seed=3:frames=200"
    )
    ((name, sequence),) = open_sequences(spec.spec(), 8, 16)
    assert name == "forest_road_intersection_s3"
    assert sequence.name == "forest_road-intersection-seed3"
    assert sequence.metadata()["drive"] == "intersection"
    with pytest.raises(DataError, match="drive=NAME"):
        parse_synthetic_spec("synth:forest_road:drive=")


def test_an_unknown_drive_in_a_spec_is_an_option_error() -> None:
    from covio.cli.options import check_sequence_specs

    with pytest.raises(OptionError, match="synth:forest_road:drive=rally: unknown drive 'rally'"):
        check_sequence_specs(["synth:forest_road:drive=rally"])


def test_experiment_seeds_and_frames_keep_the_drive() -> None:
    from covio.runs.experiment.spec import _with_frames, shift_seed

    assert shift_seed("synth:night_city:drive=highway:seed=1", 2) == (
        "synth:night_city:drive=highway:seed=201:frames=200"
    )
    assert _with_frames("synth:night_city:drive=highway:seed=1", 40) == (
        "synth:night_city:drive=highway:seed=1:frames=40"
    )
