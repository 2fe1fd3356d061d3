"""Asynchronous CoVIO: weight channel, predictor, learner process life cycle, stream API."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import multiprocessing as mp
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.data.frame import Frame, Imu
from covio.data.gating import gate_sequence
from covio.models.bundle import ModelConfig, Networks
from covio.online import Learner, OnlineConfig
from covio.realtime import (
    LearnerSettings,
    Predictor,
    RealtimeConfig,
    RealtimeOdometry,
    WeightChannel,
    WeightLayout,
)
from covio.realtime.learner import LearnerProcess, _Job, _Stop
from covio.realtime.playback import play
from covio.replay import ReplayConfig

H, W = 64, 192
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
KITTI_EXCERPT = SHARED / "kitti_odometry_excerpt"
needs_kitti_excerpt = pytest.mark.skipif(
    not KITTI_EXCERPT.is_dir(), reason=f"shared data not present ({KITTI_EXCERPT})"
)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def nets() -> Networks:
    torch.manual_seed(0)
    return Networks(ModelConfig(height=H, width=W, backbone="tiny")).eval()


def _frames(n: int, speed_mps: float = 5.0, rate_hz: float = 10.0, seed: int = 0) -> list[Frame]:
    """Random images with IMU at 100 Hz (constant speed)."""
    rng = np.random.default_rng(seed)
    K = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
    frames = []
    for i in range(n):
        t = i / rate_hz
        ts = t - np.arange(10)[::-1] / 100.0 if i else np.array([0.0])
        image = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        frames.append(Frame(image, t, K, Imu(ts, np.full(ts.size, speed_mps))))
    return frames


def _varying_speed(frames: list[Frame], mean_mps: float) -> list[Frame]:
    """The same frames with a speed that varies along the drive (so the gate drops some frames
    and every gate distance differs)."""
    return [
        dataclasses.replace(
            f,
            imu=Imu(
                f.imu.timestamps_s,
                mean_mps * (1.0 + 0.8 * np.sin(2.0 * f.imu.timestamps_s)),
            ),
        )
        for f in frames
    ]


def _check_triplets(
    triplets: Sequence[tuple[int, ...]],
    distances: Sequence[tuple[float, ...]],
    kept: list[tuple[int, float]],
    rel: float = 1e-9,
) -> None:
    """Every triplet is three consecutive kept frames and its distances are the gate's."""
    position = {index: p for p, (index, _) in enumerate(kept)}
    gate_distance = dict(kept)
    for triplet, pair in zip(triplets, distances, strict=True):
        assert all(i in position for i in triplet), (triplet, kept)
        p = position[triplet[2]]
        assert p >= 2 and tuple(i for i, _ in kept[p - 2 : p + 1]) == triplet
        assert pair == pytest.approx(
            (gate_distance[triplet[1]], gate_distance[triplet[2]]), rel=rel, abs=1e-12
        )


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it is gone for every practical purpose once reaped.
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


# ---------------------------------------------------------------------- channel
def test_layout_covers_floating_tensors_and_prefix_spans(nets: Networks) -> None:
    state = nets.state_dict()
    layout = WeightLayout.from_state_dict(state)
    floats = [k for k, v in state.items() if v.is_floating_point()]
    assert list(layout.names) == floats
    assert layout.size == sum(state[k].numel() for k in floats)
    start, stop = layout.span("pose_decoder.")
    assert stop - start == sum(p.numel() for p in nets.pose_decoder.state_dict().values())


def test_publish_and_read_round_trip(nets: Networks) -> None:
    decoder = {f"pose_decoder.{k}": v for k, v in nets.pose_decoder.state_dict().items()}
    with WeightChannel.from_state_dict(decoder) as channel:
        version, state = channel.read_state()
        assert version == 0
        assert all(torch.equal(state[k], v) for k, v in decoder.items())
        changed = {k: v + 1 for k, v in decoder.items()}
        assert channel.publish(changed, checksum=True) == 1
        version, state = channel.read_state("pose_decoder.pose_2")
        assert version == 1 and set(state) == {
            "pose_decoder.pose_2.weight",
            "pose_decoder.pose_2.bias",
        }
        assert torch.equal(state["pose_decoder.pose_2.bias"], changed["pose_decoder.pose_2.bias"])
        assert channel.read(verify=True)[0] == 1
        name = channel.spec.name
    assert not Path(f"/dev/shm/{name}").exists()


def _writer(spec: object, seconds: float, done: object) -> None:
    """Publish ``[v, v, ..., v]`` as version ``v`` at full speed."""
    channel = WeightChannel.attach(spec)  # type: ignore[arg-type]
    values = np.empty(channel.layout.size, dtype=np.float32)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        values.fill(channel.version + 1)
        channel.publish_flat(values)
    channel.close()
    done.set()  # type: ignore[attr-defined]


@pytest.mark.slow
def test_no_torn_read_under_full_speed_writer() -> None:
    size = 1 << 18  # 1 MiB per slot: a copy takes about as long as a publication
    layout = WeightLayout(("w",), ((size,),), (0,), size)
    channel = WeightChannel.create(layout, {"w": torch.zeros(size)})
    ctx = mp.get_context("spawn")
    done = ctx.Event()
    writer = ctx.Process(target=_writer, args=(channel.spec, 3.0, done), daemon=True)
    writer.start()
    try:
        while channel.version == 0 and writer.is_alive():
            time.sleep(0.001)
        reads, versions = 0, []
        out = np.empty(size, dtype=np.float32)
        while not done.is_set():
            version, values = channel.read(out=out)
            # Internally consistent: every value written by the same publication.
            assert values[0] == values[-1] == version and np.all(values == version), version
            versions.append(version)
            reads += 1
    finally:
        writer.join(10)
        channel.close()
    assert writer.exitcode == 0
    assert reads >= 1000, reads
    assert np.all(np.diff(versions) >= 0)  # never goes back
    assert len(set(versions)) > 100  # the writer really published under the readers' feet


# ---------------------------------------------------------------------- predictor, gating
def test_predictor_swaps_in_published_weights_between_frames(nets: Networks) -> None:
    torch.manual_seed(1)
    other = Networks(ModelConfig(height=H, width=W, backbone="tiny")).eval()
    other.pose_encoder.load_state_dict(nets.pose_encoder.state_dict())
    decoder = {f"pose_decoder.{k}": v.clone() for k, v in nets.pose_decoder.state_dict().items()}
    frames = _frames(3)
    with WeightChannel.from_state_dict(decoder) as channel:
        copy = Networks(nets.config)
        copy.load_state_dict(nets.state_dict())
        predictor = Predictor(copy, channel, min_distance_m=0.0)
        first = [predictor.predict(f) for f in frames[:2]]
        assert [e.weights_version for e in first] == [0, 0]
        channel.publish(
            {f"pose_decoder.{k}": v for k, v in other.pose_decoder.state_dict().items()}
        )
        third = predictor.predict(frames[2])
    assert third.weights_version == 1 and predictor.swaps == 1
    from covio.batch import image_to_tensor
    from covio.geometry import pose_vector_to_matrix

    with torch.no_grad():
        aa, t = other.pose(
            image_to_tensor(frames[1].image)[None], image_to_tensor(frames[2].image)[None]
        )
    expected = pose_vector_to_matrix(aa.double(), t.double())[0].numpy()
    np.testing.assert_allclose(third.pose, expected, atol=1e-6)
    assert np.allclose(first[0].pose, np.eye(4))


def _gyro_frames() -> tuple[np.ndarray, list[Frame]]:
    """Varying speed, a constant gyro rate (camera axes, mostly yaw) at every IMU sample."""
    omega = np.array([0.01, 0.3, -0.02])  # rad/s, camera axes (mostly yaw)
    frames = [
        dataclasses.replace(
            f,
            imu=dataclasses.replace(
                f.imu, angular_velocity_radps=np.tile(omega, (f.imu.timestamps_s.size, 1))
            ),
        )
        for f in _varying_speed(_frames(12), 5.0)
    ]
    return omega, frames


def test_predictor_with_gyro_rotation_is_the_synchronous_learners_pose(nets: Networks) -> None:
    """gyro='rotation' in the real-time predictor: the same poses as the synchronous learner's
    (adapt off), and by hand: each kept pose turns by the gyro integrated since the previous
    kept frame (a constant rate: exactly ω·Δt) and moves by the IMU distance."""
    from covio.data.frame import DataError
    from covio.inertial import so3_exp

    omega, frames = _gyro_frames()
    copy = Networks(nets.config)
    copy.load_state_dict(nets.state_dict())
    predictor = Predictor(copy, min_distance_m=0.6, gyro_rotation=True)
    got = [predictor.predict(f) for f in frames]
    learner = Learner(_copy(nets), OnlineConfig(adapt=False, gyro="rotation", min_distance_m=0.6))
    expected = [learner.step(f) for f in frames]
    assert [e.kept for e in got] == [r.kept for r in expected]
    assert 4 <= sum(e.kept for e in got) < len(frames)  # the gate drops some frames
    for estimate, result in zip(got, expected, strict=True):
        np.testing.assert_allclose(estimate.T_world_cam, result.T_world_cam, atol=1e-9)
    kept = [i for i, e in enumerate(got) if e.kept]
    for a, b in itertools.pairwise(kept[1:]):  # from the second kept pair on (the first: identity)
        T_b_a = got[b].pose
        dt = frames[b].timestamp_s - frames[a].timestamp_s
        np.testing.assert_allclose(T_b_a[:3, :3].T, so3_exp(omega * dt), atol=1e-9)
        distance = expected[b].distance_m
        assert distance > 0.6
        np.testing.assert_allclose(np.linalg.norm(T_b_a[:3, 3]), distance, rtol=1e-9)
    bare = Predictor(copy, min_distance_m=0.6, gyro_rotation=True)
    with pytest.raises(DataError, match="angular_velocity_radps"):
        bare.predict(_frames(1)[0])


def test_realtime_odometry_passes_gyro_rotation_to_its_predictor(nets: Networks) -> None:
    _, frames = _gyro_frames()
    online = OnlineConfig(adapt=False, gyro="rotation", min_distance_m=0.6)
    odometry = RealtimeOdometry(_copy(nets), RealtimeConfig(LearnerSettings(online), adapt=False))
    odometry.start()
    try:
        got = [odometry.push_frame(f).T_world_cam for f in frames]
    finally:
        odometry.stop()
    learner = Learner(_copy(nets), online)
    for T, frame in zip(got, frames, strict=True):
        np.testing.assert_allclose(T, learner.step(frame).T_world_cam, atol=1e-9)


def test_realtime_config_refuses_what_the_predictor_cannot_run() -> None:
    with pytest.raises(ValueError, match="baselines"):
        RealtimeConfig(learner=LearnerSettings(online=OnlineConfig(baseline="imu", adapt=False)))
    RealtimeConfig(learner=LearnerSettings(online=OnlineConfig(gyro="rotation")))
    RealtimeConfig(learner=LearnerSettings(online=OnlineConfig(gyro="loss", loss=_gyro_loss())))


@pytest.mark.heavy
def test_the_async_learners_jobs_carry_the_gyro_losss_targets(nets: Networks) -> None:
    """gyro='loss' in the asynchronous learner: the main process integrates the gyro between
    kept frames and each job carries the turns of its two pairs (by hand: −ω·Δt for a constant
    rate, PoseNet's convention); the step on such a job is the synchronous gyro-loss step."""
    from covio.realtime.learner import LearnerProcess

    omega, frames = _gyro_frames()
    config = OnlineConfig(
        gyro="loss",
        loss=_gyro_loss(),
        update_cycles=1,
        batch_size=2,
        min_distance_m=0.6,
        replay=ReplayConfig(threshold=1.01),
    )
    decoders = {f"pose_decoder.{k}": v for k, v in nets.pose_decoder.state_dict().items()}
    jobs = []
    with WeightChannel.from_state_dict(decoders) as channel:
        process = LearnerProcess("unused", channel, LearnerSettings(online=config))
        for i, frame in enumerate(frames):  # never started: only the main process's side
            process.offer(frame, i)
            job = process._pending
            if job is not None and (not jobs or jobs[-1].triplet != job.triplet):
                jobs.append(job)
    assert len(jobs) >= 3
    sync, given = Learner(_copy(nets), config), Learner(_copy(nets), config)
    sync.begin_sequence("s")
    given.begin_sequence("s")
    adapted = {r.index: r for r in (sync.step(f, i) for i, f in enumerate(frames)) if r.adapted}
    for job in jobs:
        a, b, c = job.triplet
        assert job.rotations is not None and job.rotations.shape == (2, 3)
        for (start, end), turn in zip(((a, b), (b, c)), job.rotations, strict=True):
            dt = frames[end].timestamp_s - frames[start].timestamp_s
            np.testing.assert_allclose(turn, -omega * dt, atol=1e-9)
        result = given.adapt_triplet(
            job.triplet, job.images, job.intrinsics, job.distances_m, job.rotations
        )
        expected = adapted[c]
        assert result.losses == expected.losses and result.losses["rotation"] > 0
        np.testing.assert_array_equal(result.pose, expected.pose)
    assert given.updates == sync.updates > 0
    with pytest.raises(ValueError, match=r"rotations: the gyro loss"):
        given.adapt_triplet(job.triplet, job.images, job.intrinsics, job.distances_m)
    with pytest.raises(ValueError, match=r"rotations: expected finite \(2, 3\)"):
        given.adapt_triplet(
            job.triplet, job.images, job.intrinsics, job.distances_m, job.rotations[:1]
        )


def _gyro_loss():  # type: ignore[no-untyped-def]
    from covio.losses import LossConfig

    return LossConfig(rotation_weight=0.5)


# ---------------------------------------------------------------------- learner process
@pytest.mark.slow
def test_learner_skips_publishes_every_k_survives_crash_and_leaves_no_process(
    nets: Networks,
) -> None:
    k = 2
    settings = LearnerSettings(
        online=OnlineConfig(update_cycles=1, batch_size=2, min_distance_m=0.2),
        publish_every=k,
        extra_delay_s=0.4,  # slowed down: 2 or more frames arrive during each step at 5 Hz
    )
    config = RealtimeConfig(learner=settings)
    frames = _frames(40)
    odometry = RealtimeOdometry(_copy(nets), config).start()
    learner = odometry.learner
    assert learner is not None and learner.status == "running"
    shm_name = odometry.channel.spec.name  # type: ignore[union-attr]
    first_pid = learner.pid
    try:
        result = play(odometry, frames[:25], rate_hz=5.0, drain_s=10.0)
        # Every frame gets a pose, in order, through get() too.
        assert len(result.estimates) == 25
        got = [odometry.get() for _ in range(25)]
        assert [e.index for e in got if e is not None] == list(range(25))
        assert odometry.get() is None
        assert all(np.isfinite(e.pose).all() for e in result.estimates)
        # Slowed down, the learner skips update steps: it took far fewer triplets than formed
        # (every frame is kept, 0.5 m apart: frames 2..24 each complete one).
        reports = result.reports
        assert result.triplets == 23 and len(result.kept_distances_m) == 25
        assert result.skipped > 0 and len(reports) + result.skipped == 23
        assert sum(r.skipped_before for r in reports) == result.skipped
        assert any(r.skipped_before > 0 for r in reports)
        # ...but every update is on three consecutive frames 0.5 m apart, never a wide baseline.
        assert all(r.triplet == (r.index - 2, r.index - 1, r.index) for r in reports)
        assert all(r.distances_m == pytest.approx((0.5, 0.5), rel=1e-9) for r in reports)
        # Publication every K adapted steps, and the predictor follows.
        adapted = [r for r in reports if r.adapted]
        assert len(adapted) >= k + 1  # at least one publication and a step after it
        for r in adapted:
            expected = r.adapted_steps // k if r.adapted_steps % k == 0 else None
            assert r.published_version == expected
        published = max(r.published_version or 0 for r in reports)
        last = odometry.push_frame(frames[25])
        assert last.weights_version == published
        versions = [e.weights_version for e in result.estimates]
        assert np.all(np.diff(versions) >= 0) and versions[-1] >= 1

        # Crash: the learner dies, it is reported, the predictor keeps going on the last weights.
        assert first_pid is not None
        os.kill(first_pid, 9)
        deadline = time.monotonic() + 10
        while learner.status != "dead" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert learner.status == "dead" and odometry.learner_error
        for f in frames[26:30]:
            estimate = odometry.push_frame(f)
            assert estimate.weights_version == published and np.isfinite(estimate.pose).all()
        # Restart: a new process, from the last published weights, publishing further.
        odometry.restart_learner()
        assert learner.status == "running" and learner.pid != first_pid
        play(odometry, frames[30:40], rate_hz=10.0, drain_s=10.0)
        assert odometry.push_frame(frames[39]).weights_version > published
    finally:
        pids = [p for p in (first_pid, learner.pid) if p is not None]
        odometry.stop()
    assert learner.status == "stopped"
    assert not mp.active_children()
    assert not any(_pid_exists(p) for p in pids)
    assert not Path(f"/dev/shm/{shm_name}").exists()


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to split")
def test_split_cpus_pins_the_learner_and_the_predictors_thread_apart_and_gives_them_back(
    nets: Networks, monkeypatch: pytest.MonkeyPatch
) -> None:
    import threading

    own = sorted(os.sched_getaffinity(0))
    settings = LearnerSettings(online=OnlineConfig(update_cycles=1, batch_size=1))
    config = RealtimeConfig(learner=settings, split_cpus=True)
    frames = _frames(6)
    seen: dict[str, set[int]] = {}

    def predict_here() -> None:  # a thread of its own, as the node's predictor
        odometry.push_frame(frames[0])
        seen["during"] = os.sched_getaffinity(0)
        seen["native_id"] = {threading.get_native_id()}

    odometry = RealtimeOdometry(_copy(nets), config).start()  # stop() writes its weights
    try:
        assert odometry.learner is not None and odometry.learner.pid is not None
        assert os.sched_getaffinity(odometry.learner.pid) == {own[-1]}
        assert odometry.cpu_split == {
            "split": True,
            "predictor_cpus": own[:-1],
            "learner_cpus": own[-1:],
        }
        before = os.sched_getaffinity(0)
        odometry.push_frame(frames[1])
        assert os.sched_getaffinity(0) == set(own[:-1])  # this thread, pinned by predict
        worker = threading.Thread(target=predict_here)
        worker.start()
        worker.join()
        assert seen["during"] == set(own[:-1])
    finally:
        odometry.stop()
    assert os.sched_getaffinity(0) == before  # given back by stop()
    # Given learner CPUs win; a learner of as many threads as CPUs: nothing is pinned.
    pinned = RealtimeConfig(learner=dataclasses.replace(settings, cpus=(own[0],)), split_cpus=True)
    assert RealtimeOdometry(nets, pinned)._split_cpus()[0].cpus == (own[0],)
    wide = dataclasses.replace(settings, num_threads=len(own))
    odometry = RealtimeOdometry(nets, RealtimeConfig(learner=wide, split_cpus=True))
    assert odometry._split_cpus() == (wide, ())
    assert odometry.cpu_split["split"] is False and f"{len(own)} CPU(s)" in str(
        odometry.cpu_split["why"]
    )
    with pytest.raises(ValueError, match="cpus: CPU numbers >= 0"):
        LearnerSettings(cpus=(-1,))
    # A CPU the machine does not give: the learner's start fails and says which.
    absent = RealtimeConfig(learner=dataclasses.replace(settings, cpus=(4095,)))
    with pytest.raises(RuntimeError, match=r"learner cpus \[4095\]"):
        RealtimeOdometry(_copy(nets), absent).start()
    assert not mp.active_children()


@pytest.mark.slow
def test_learner_that_cannot_start_is_reported_and_leaves_no_process(tmp_path: Path) -> None:
    bad = tmp_path / "not-networks.pt"
    bad.write_bytes(b"not a torch file")
    decoder = {"pose_decoder.w": torch.zeros(4)}
    with WeightChannel.from_state_dict(decoder) as channel:
        learner = LearnerProcess(bad, channel, LearnerSettings(start_timeout_s=60))
        with pytest.raises(RuntimeError, match="failed to start"):
            learner.start()
    assert learner.status == "dead" and learner.errors
    assert learner.exitcode not in (None, 0)
    assert not mp.active_children()


# ---------------------------------------------------------------------- covio run --async
@pytest.mark.slow
def test_covio_run_async_writes_the_adapt_layout_plus_latency(
    nets: Networks, tmp_path: Path
) -> None:
    from covio.cli import main
    from covio.evaluation.rundir import read_log
    from covio.models.checkpoint import save_checkpoint

    save_checkpoint(nets, tmp_path / "ckpt")
    argv = ["run", "--async", "--rate-hz", "10", "--checkpoint", str(tmp_path / "ckpt")]
    argv += ["--precision", "fp32"]  # not the CPU-chosen default: fp32 references
    argv += ["--out", str(tmp_path / "run"), "--update-cycles", "1", "--batch-size", "2"]
    argv += ["--lengths-m", "5", "10", "--learner-delay-s", "0.5", "synth:sunny_city:frames=24"]
    argv += ["--predictor-backend", "auto", "--split-cpus", "on"]
    before = os.sched_getaffinity(0)
    assert main(argv) == 0
    assert os.sched_getaffinity(0) == before  # the predictor's thread got its CPUs back
    (folder,) = [p for p in (tmp_path / "run").iterdir() if p.is_dir()]
    for name in (
        "trajectory_kitti.txt",
        "trajectory_tum.txt",
        "gt_kitti.txt",
        "learner.pt",
        "weights/covio.json",
    ):
        assert (folder / name).is_file(), name
    assert (folder / "buffer").is_dir()
    log = read_log(folder / "log.csv")
    assert len(log["frame"]) == 24 and np.all(log["latency_s"] > 0)
    took = log["learner_took"] == 1
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["learner_triplets"] == np.sum(log["learner_kept"] == 1) - 2
    assert took.sum() < metrics["learner_triplets"] and np.nansum(log["learner_skipped_before"]) > 0
    assert metrics["learner_skipped"] == metrics["learner_triplets"] - took.sum()
    assert metrics["learner_adapted_fraction"] == pytest.approx(
        np.sum(log["learner_adapted"] == 1) / metrics["learner_triplets"]
    )
    kept_frames = np.flatnonzero(log["learner_kept"] == 1).tolist()
    for i in np.flatnonzero(took):
        triplet = [int(log[f"learner_triplet_{k}"][i]) for k in range(3)]
        p = kept_frames.index(int(i))
        assert triplet == kept_frames[p - 2 : p + 1]
    assert np.all(np.diff(log["weights_version"]) >= 0)
    assert "t_err_percent" in metrics
    # --predictor-backend auto: ONNX Runtime runs the encoder where it is installed
    from covio.export.pose_encoder import unavailable_reason

    ort = unavailable_reason() is None
    assert metrics["predictor_backend"] == ("onnxruntime" if ort else "torch")
    assert json.loads((tmp_path / "run" / "run.json").read_text())["predictor_backend"] == "auto"
    own = sorted(before)
    expected_split = (
        {"split": True, "predictor_cpus": own[:-1], "learner_cpus": own[-1:]}
        if len(own) > 1
        else {"split": False, "why": "1 CPU(s) for a learner of 1 thread(s) and the predictor"}
    )
    assert metrics["cpu_split"] == expected_split
    assert not mp.active_children()


@pytest.mark.slow
def test_covio_run_async_trains_with_the_gyro_loss(
    nets: Networks, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--async --gyro loss+rotation: the learner adapts with the gyro's turns as targets and the
    predictor takes its rotation from the gyro (the synthetic drive has one); with --catch-up
    and a slowed learner, skipped triplets (with their turns) join its steps."""
    from covio.cli import main
    from covio.evaluation.rundir import read_log
    from covio.models.checkpoint import save_checkpoint

    save_checkpoint(nets, tmp_path / "ckpt")
    argv = ["run", "--async", "--rate-hz", "10", "--checkpoint", str(tmp_path / "ckpt")]
    argv += ["--precision", "fp32"]  # not the CPU-chosen default: fp32 references
    argv += ["--out", str(tmp_path / "run"), "--update-cycles", "1", "--batch-size", "1"]
    argv += ["--gyro", "loss+rotation", "--gyro-loss-weight", "0.5", "--no-weights"]
    argv += ["--lengths-m", "5", "--predictor-backend", "torch", "--drain-s", "30"]
    argv += ["--catch-up", "2", "--learner-delay-s", "0.3"]
    assert main([*argv, "synth:forest_road:drive=intersection:frames=16"]) == 0
    (folder,) = [p for p in (tmp_path / "run").iterdir() if p.is_dir()]
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["learner_adapted_steps"] >= 1 and metrics["learner_recent_triplets"] >= 1
    assert metrics["learner_trained_fraction"] > metrics["learner_adapted_fraction"]
    log = read_log(folder / "log.csv")
    assert np.isfinite(log["loss"]).any()
    online = json.loads((tmp_path / "run" / "run.json").read_text())["online"]
    assert online["gyro"] == "loss+rotation" and online["loss"]["rotation_weight"] == 0.5
    assert json.loads((tmp_path / "run" / "run.json").read_text())["catch_up"] == 2
    synchronous = ["run", "--catch-up", "1", "--checkpoint", str(tmp_path / "ckpt")]
    assert main([*synchronous, "--out", str(tmp_path / "sync"), "synth:forest_road"]) == 2
    assert "--catch-up trains on the asynchronous learner's skipped" in capsys.readouterr().err


# ---------------------------------------------------------------------- triplets of the learner
def _copy(nets: Networks) -> Networks:
    copy = Networks(nets.config)
    copy.load_state_dict(nets.state_dict())
    return copy


@pytest.mark.heavy
def test_adapt_triplet_is_the_synchronous_step_on_the_same_triplet(nets: Networks) -> None:
    config = OnlineConfig(
        update_cycles=2, batch_size=2, min_distance_m=0.3, replay=ReplayConfig(threshold=1.01)
    )
    frames = _varying_speed(_frames(7), 2.0)
    kept = list(gate_sequence(frames, config.min_distance_m))
    assert 4 <= len(kept) < 7  # the gate drops some frames
    base = _copy(nets)
    sync, given = Learner(_copy(base), config), Learner(_copy(base), config)
    sync.begin_sequence("s")
    given.begin_sequence("s")
    adapted = {r.index: r for r in (sync.step(f, i) for i, f in enumerate(frames)) if r.adapted}
    assert sorted(adapted) == [i for i, _, _ in kept[2:]]
    for p in range(2, len(kept)):
        (a, fa, _), (b, fb, db), (c, fc, dc) = kept[p - 2 : p + 1]
        triplet = (fa, fb, fc)
        result = given.adapt_triplet(
            (a, b, c),
            np.stack([f.image for f in triplet]),
            np.stack([f.intrinsics for f in triplet]),
            (db, dc),
        )
        expected = adapted[c]
        assert result.index == c and result.adapted and result.key == expected.key
        assert result.losses == expected.losses and result.first_loss == expected.first_loss
        assert (result.added, result.replay_samples) == (expected.added, expected.replay_samples)
        np.testing.assert_array_equal(result.pose, expected.pose)
    assert given.updates == sync.updates > 0
    assert given.buffer.keys() == sync.buffer.keys()
    for (name, x), y in zip(
        given.nets.state_dict().items(), sync.nets.state_dict().values(), strict=True
    ):
        assert torch.equal(x, y), name


def _decoder_channel(nets: Networks) -> WeightChannel:
    decoders = {f"pose_decoder.{k}": v for k, v in nets.pose_decoder.state_dict().items()}
    return WeightChannel.from_state_dict(decoders)


def _offer_all(
    process: LearnerProcess,
    predictor: Predictor,
    frames: list[Frame],
    also: LearnerProcess | None = None,
) -> list[_Job]:
    """Every frame through the predictor and into ``process`` (never started: only the main
    process's side; ``also`` gets the frames without the maps); the distinct triplets that
    entered its mailbox, in order."""
    jobs: list[_Job] = []
    for i, frame in enumerate(frames):
        predictor.predict(frame)
        process.offer(frame, i, predictor.last_pair_feature)
        if also is not None:
            also.offer(frame, i)
        job = process._pending
        if job is not None and (not jobs or jobs[-1].triplet != job.triplet):
            jobs.append(job)
    return jobs


def test_the_learner_takes_the_predictors_pose_features_for_the_same_step(
    nets: Networks,
) -> None:
    """The predictor's encoder maps of each kept pair travel with the triplet (only where the
    pair is the learner's own), equal PoseNet's encoder on the job's images (computed here
    independently), and a step on them is the step that encodes the pairs itself."""
    config = OnlineConfig(
        update_cycles=2, batch_size=2, min_distance_m=0.3, replay=ReplayConfig(threshold=1.01)
    )
    frames = _varying_speed(_frames(9), 2.0)
    predictor = Predictor(_copy(nets), None, min_distance_m=config.min_distance_m)
    with _decoder_channel(nets) as channel:
        process = LearnerProcess("unused", channel, LearnerSettings(online=config))
        jobs = _offer_all(process, predictor, frames)
        # A pair that is not the learner's (another earlier frame) is not kept.
        unshared = LearnerProcess("unused", channel, LearnerSettings(online=config))
        for i, frame in enumerate(frames[:5]):
            predictor.predict(frame)
            feature = predictor.last_pair_feature
            unshared.offer(frame, i, None if feature is None else (feature[0] - 1, feature[1]))
        assert unshared._pending is not None and unshared._pending.pose_features is None
    assert len(jobs) >= 3
    images = torch.from_numpy(np.stack([j.images for j in jobs])).permute(0, 1, 4, 2, 3) / 255
    with torch.no_grad():
        for job, triplet in zip(jobs, images, strict=True):
            pairs = torch.stack([torch.cat([triplet[0], triplet[1]]), torch.cat(list(triplet[1:]))])
            expected = nets.pose_encoder(pairs)[-1]
            assert job.pose_features is not None and job.pose_features.dtype == np.float32
            np.testing.assert_allclose(job.pose_features, expected.numpy(), rtol=1e-4, atol=1e-5)
    own, shared = Learner(_copy(nets), config), Learner(_copy(nets), config)
    own.begin_sequence("s")
    shared.begin_sequence("s")
    for job in jobs:
        # Each step from the same weights and optimiser state (over several steps Adam's
        # normalised updates carry the features' float rounding on, chaotically on random
        # images); the buffers and random draws agree by themselves.
        shared.nets.load_state_dict(own.nets.state_dict())
        shared.optimizer.load_state_dict(copy.deepcopy(own.optimizer.state_dict()))
        before = {k: v.clone() for k, v in own.nets.state_dict().items()}
        args = (job.triplet, job.images, job.intrinsics, job.distances_m)
        a = own.adapt_triplet(*args)
        b = shared.adapt_triplet(*args, pose_features=job.pose_features)
        assert b.shared_pose_features and not a.shared_pose_features
        assert (b.replay_samples, b.key, b.added) == (a.replay_samples, a.key, a.added)
        # The losses are the last of c = 2 cycles, after one Adam step in which rounding flips
        # the sign of near-zero gradients (see below): equal to 1e-3, where a wrong map moves
        # them by per cents.
        assert b.losses == pytest.approx(a.losses, rel=1e-3, abs=1e-8)
        np.testing.assert_allclose(b.pose, a.pose, atol=1e-5)
        # Adam's steps: the same up to where a gradient near zero meets the rounding (its first
        # step is the gradient's sign, which rounding flips there for about 0.1 % of a tensor's
        # weights, enough to move a norm-based gap by several per cent in some builds): the
        # updates' signs agree on at least 99 % of every tensor's moved weights (a wrong map
        # changes the gradient everywhere).
        after = own.nets.state_dict()
        for name, x in shared.nets.state_dict().items():
            moved = after[name] - before[name]
            if x.is_floating_point() and moved.any():
                mask = moved != 0
                same = torch.sign(x - before[name])[mask] == torch.sign(moved)[mask]
                assert float(same.float().mean()) >= 0.99, name
    assert shared.updates == own.updates > 0 and len(shared.buffer) > 1  # replay rows ran
    source = nets.state_dict()
    for name, x in shared.nets.state_dict().items():
        if name.startswith(("depth_encoder.", "pose_encoder.")):
            assert torch.equal(x, source[name]), name


class _NoPipe:
    def poll(self, timeout: float) -> bool:
        raise AssertionError("the mailbox held a job: the pipe is not read")


def test_catch_up_hands_the_skipped_triplets_to_the_next_step_and_trains_on_them(
    nets: Networks,
) -> None:
    """With ``catch_up = 2`` the mailbox keeps the last two triplets it replaced and the job
    carries them, oldest first (none with 0). The step's first loss is the mean of each
    triplet's own first loss (rows weigh 1/b; computed here by a fresh learner per triplet, so
    the rows are not jittered), only the current triplet is offered to the buffer, and a step
    on the predictor's maps of all three rows is the step that encodes them itself."""
    config = OnlineConfig(
        update_cycles=1, batch_size=2, min_distance_m=0.3, replay=ReplayConfig(threshold=1.01)
    )
    frames = _varying_speed(_frames(9), 2.0)
    predictor = Predictor(_copy(nets), None, min_distance_m=config.min_distance_m)
    with _decoder_channel(nets) as channel:
        process = LearnerProcess("unused", channel, LearnerSettings(online=config, catch_up=2))
        plain = LearnerProcess("unused", channel, LearnerSettings(online=config))
        offered = _offer_all(process, predictor, frames, also=plain)
        assert len(offered) >= 4 and process.skipped == len(offered) - 1
        # A triplet dropped from the mailbox takes the ones it had passed with it.
        dropped = LearnerProcess("unused", channel, LearnerSettings(online=config, catch_up=2))
        before = _offer_all(dropped, predictor, frames[:6])
        assert len(before) >= 2 and dropped._passed and dropped.drop_pending()
        assert not dropped._passed and dropped._pending is None
        after = _offer_all(dropped, predictor, frames[6:])
        taken = dropped._next_job(_NoPipe())  # type: ignore[arg-type]
        assert not isinstance(taken, _Stop) and taken.triplet == after[-1].triplet
        assert {r.triplet for r in taken.recent} <= {j.triplet for j in after[:-1]}
        job = process._next_job(_NoPipe())  # type: ignore[arg-type]
        assert not isinstance(job, _Stop) and not process._passed
        assert plain._next_job(_NoPipe()).recent == ()  # type: ignore[arg-type, union-attr]
    assert job.triplet == offered[-1].triplet and job.skipped_before == len(offered) - 1
    assert [r.triplet for r in job.recent] == [j.triplet for j in offered[-3:-1]]
    recent = [r.gated() for r in job.recent]
    args = (job.triplet, job.images, job.intrinsics, job.distances_m)
    alone = []
    for gated in (job.gated(), *recent):
        single = Learner(_copy(nets), config)
        single.begin_sequence("s")
        alone.append(
            single.adapt_triplet(
                gated.indices, gated.images, gated.intrinsics, gated.distances_m
            ).first_loss
        )
    own, shared = Learner(_copy(nets), config), Learner(_copy(nets), config)
    own.begin_sequence("s")
    shared.begin_sequence("s")
    unshared = [dataclasses.replace(r, pose_features=None) for r in recent]
    a = own.adapt_triplet(*args, recent=unshared)
    b = shared.adapt_triplet(*args, pose_features=job.pose_features, recent=recent)
    assert a.recent_triplets == b.recent_triplets == 2 and a.replay_samples == 0
    assert a.first_loss == pytest.approx(float(np.mean(alone)), rel=1e-4)
    assert list(own.buffer.keys()) == list(shared.buffer.keys()) == [a.key] and a.added
    assert b.shared_pose_features and not a.shared_pose_features
    assert b.losses == pytest.approx(a.losses, rel=1e-5, abs=1e-8)
    np.testing.assert_allclose(b.pose, a.pose, atol=1e-5)
    # With replay rows after the caught-up ones (the buffer filled by an earlier step, the
    # same in both learners): the given maps of three rows, the replay row's encoded.
    own, shared = Learner(_copy(nets), config), Learner(_copy(nets), config)
    for learner in (own, shared):
        learner.begin_sequence("s")
        first = offered[0]
        learner.adapt_triplet(first.triplet, first.images, first.intrinsics, first.distances_m)
    a = own.adapt_triplet(*args, recent=unshared)
    b = shared.adapt_triplet(*args, pose_features=job.pose_features, recent=recent)
    assert a.replay_samples == b.replay_samples == 1 and b.shared_pose_features
    assert b.losses == pytest.approx(a.losses, rel=1e-5, abs=1e-8)
    np.testing.assert_allclose(b.pose, a.pose, atol=1e-5)
    bad = dataclasses.replace(recent[0], images=recent[0].images[:, ::2])
    i, j, k = bad.indices
    with pytest.raises(ValueError, match=rf"frames {i}, {j}, {k}\): images"):
        own.adapt_triplet(*args, recent=[bad])
    with pytest.raises(ValueError, match="catch_up: an integer >= 0"):
        LearnerSettings(catch_up=-1)


def test_adapt_triplet_names_the_frames_of_bad_input(nets: Networks) -> None:
    learner = Learner(_copy(nets), OnlineConfig(update_cycles=1, batch_size=1))
    images = np.zeros((3, H, W, 3), np.uint8)
    K = _frames(1)[0].intrinsics
    with pytest.raises(ValueError, match=r"frames 4, 5, 6\): images: .*\(3, 64, 192, 3\)"):
        learner.adapt_triplet((4, 5, 6), images[:, ::2], K, (0.3, 0.3))
    with pytest.raises(ValueError, match="indices: expected 3 increasing"):
        learner.adapt_triplet((4, 4, 6), images, K, (0.3, 0.3))
    with pytest.raises(ValueError, match=r"frames 4, 5, 6\): distances_m"):
        learner.adapt_triplet((4, 5, 6), images, K, (0.3, float("nan")))
    with pytest.raises(ValueError, match=r"frames 4, 5, 6\): intrinsics"):
        learner.adapt_triplet((4, 5, 6), images, K[:2], (0.3, 0.3))
    with pytest.raises(ValueError, match=r"frames 4, 5, 6\): pose_features: expected a float"):
        learner.adapt_triplet((4, 5, 6), images, K, (0.3, 0.3), pose_features=np.zeros((2, 3)))
    assert learner.updates == 0 and len(learner.buffer) == 0


@pytest.mark.slow
def test_slowed_learner_trains_on_consecutive_kept_triplets_with_the_gate_distances(
    nets: Networks,
) -> None:
    config = OnlineConfig(update_cycles=1, batch_size=2, min_distance_m=0.3)
    frames = _varying_speed(_frames(40), 2.0)
    kept = [(i, d) for i, _, d in gate_sequence(frames, config.min_distance_m)]
    assert 10 < len(kept) < 40  # the gate drops some frames
    settings = LearnerSettings(online=config, extra_delay_s=0.3)
    odometry = RealtimeOdometry(_copy(nets), RealtimeConfig(learner=settings)).start()
    try:
        result = play(odometry, frames, rate_hz=10.0, drain_s=10.0)
    finally:
        odometry.stop()
    # The main process's gate is an independent gate's, frame by frame.
    assert result.kept_distances_m == pytest.approx(dict(kept), rel=1e-12)
    assert result.triplets == len(kept) - 2
    # Slowed down, it skipped update steps, and yet every update it made is on three
    # consecutive kept frames with the distances the gate measured.
    reports = result.reports
    assert result.skipped > 0 and len(reports) >= 3
    assert len(reports) + result.skipped == result.triplets
    _check_triplets([r.triplet for r in reports], [r.distances_m for r in reports], kept)
    assert all(a.index < b.index for a, b in itertools.pairwise(reports))
    # The replay buffer only saw triplets trained on (one offer each).
    assert reports[-1].buffer_size <= len(reports)
    metrics = result.metrics()
    fraction = metrics["learner_adapted_fraction"]
    assert isinstance(fraction, float) and 0 < fraction < 1
    assert fraction == pytest.approx(len(reports) / result.triplets)
    # The log says which triplet each update used.
    log = result.log()
    took = np.flatnonzero(log["learner_took"] == 1)
    assert took.tolist() == [r.index for r in reports]
    for i, r in zip(took, reports, strict=True):
        assert tuple(int(log[f"learner_triplet_{k}"][i]) for k in range(3)) == r.triplet
    assert np.flatnonzero(log["learner_kept"] == 1).tolist() == [i for i, _ in kept]


@pytest.mark.slow
@pytest.mark.needs_shared
@needs_kitti_excerpt
def test_covio_run_async_on_the_kitti_excerpt_logs_consecutive_triplets(
    nets: Networks, tmp_path: Path
) -> None:
    import warnings

    from covio.cli import main
    from covio.data.kitti import KittiSequence
    from covio.evaluation.rundir import read_log
    from covio.models.checkpoint import save_checkpoint

    save_checkpoint(nets, tmp_path / "ckpt")
    argv = ["run", "--async", "--checkpoint", str(tmp_path / "ckpt"), "--out", str(tmp_path)]
    argv += ["--precision", "fp32"]  # not the CPU-chosen default: fp32 references
    argv += ["--update-cycles", "1", "--batch-size", "2", "--lengths", "10,20", "--no-weights"]
    argv += ["--learner-delay", "0.2", "--nominal-rate-hz", "10", "--speed-from-poses"]
    argv += ["--predictor-backend", "torch"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # speed from the ground-truth poses
        assert main([*argv, str(KITTI_EXCERPT)]) == 0
        sequence = KittiSequence(KITTI_EXCERPT, "06", nominal_rate_hz=10, speed_from_poses=True)
    kept = [(i, d) for i, _, d in gate_sequence(list(sequence), 0.2)]
    assert len(kept) == 51  # ~1.2 m between frames
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir() and p.name != "ckpt"]
    log = read_log(folder / "log.csv")
    metrics = json.loads((folder / "metrics.json").read_text())
    took = np.flatnonzero(log["learner_took"] == 1)
    assert metrics["learner_triplets"] == 49 and 3 <= took.size < 49
    assert metrics["learner_skipped"] == 49 - took.size
    assert metrics["learner_adapted_fraction"] == pytest.approx(took.size / 49)
    triplets = [tuple(int(log[f"learner_triplet_{k}"][i]) for k in range(3)) for i in took]
    distances = [(log["learner_distance_0_m"][i], log["learner_distance_1_m"][i]) for i in took]
    _check_triplets(triplets, distances, kept, rel=1e-6)  # the log holds 9 digits
    assert all(1.0 < d < 1.5 for pair in distances for d in pair)
    assert np.isfinite(metrics["t_err_percent"])
    assert metrics["predictor_backend"] == "torch"
