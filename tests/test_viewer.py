"""The live view (covio.viewer): a WebSocket client receives every advertised channel during a
short synthetic run, the MCAP recording has one message per frame per channel, and neither an
absent nor a stalled client changes the run's poses."""

from __future__ import annotations

import base64
import collections
import json
import os
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.cli import run_covio

pytest.importorskip("foxglove")
mcap_reader = pytest.importorskip("mcap.reader")

from covio.models.bundle import ModelConfig, Networks  # noqa: E402
from covio.models.checkpoint import save_checkpoint  # noqa: E402
from covio.online import Learner, OnlineConfig  # noqa: E402
from covio.runs import SequenceRecord  # noqa: E402
from covio.runs.sequence import step_frames  # noqa: E402
from covio.specs import open_sequences  # noqa: E402
from covio.viewer import TOPICS, LiveView, colourise_disparity, matrix_to_quaternion  # noqa: E402

H = W = 64
FRAMES = 6
SPEC = f"synth:forest_road:frames={FRAMES}"
FAST = OnlineConfig(update_cycles=1)
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def networks() -> Networks:
    torch.manual_seed(0)
    return Networks(ModelConfig(height=H, width=W, backbone="tiny"))


def _run(networks: Networks, observer: LiveView | None) -> np.ndarray:
    """The synchronous learner over the synthetic sequence from the same start; its poses."""
    import copy

    [(name, sequence)] = open_sequences([SPEC], H, W, None, {})
    learner = Learner(copy.deepcopy(networks), FAST)
    learner.begin_sequence(name)
    record = step_frames(learner, sequence, SequenceRecord(name), observer=observer)
    return np.stack(record.poses)


def _mcap_counts(path: Path) -> collections.Counter[str]:
    with path.open("rb") as f:
        return collections.Counter(
            c.topic for _, c, _ in mcap_reader.make_reader(f).iter_messages()
        )


# ---------------------------------------------------------------- a minimal WebSocket client
# The SDK 0.30 server speaks "foxglove.sdk.v1" (the successor of "foxglove.websocket.v1", the
# same messages); offer both, as the Foxglove app does.
PROTOCOLS = "foxglove.sdk.v1, foxglove.websocket.v1"


class FoxgloveClient:
    """Just enough RFC 6455 for the Foxglove WebSocket protocol's server-to-client side."""

    def __init__(self, port: int, timeout_s: float = 10.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {PROTOCOLS}\r\n\r\n"
            ).encode()
        )
        response = b""
        while b"\r\n\r\n" not in response:
            response += self.sock.recv(1)
        status = response.split(b"\r\n", 1)[0]
        assert b" 101 " in status, response
        assert b"sec-websocket-protocol: foxglove." in response.lower()

    def _read(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.sock.recv(n - len(out))
            if not chunk:
                raise ConnectionError("server closed the connection")
            out += chunk
        return out

    def receive(self) -> str | bytes:
        """The next text (str) or binary (bytes) message; answers pings."""
        parts: list[bytes] = []
        kind = None
        while True:
            first, second = self._read(2)
            opcode, length = first & 0x0F, second & 0x7F
            if length == 126:
                (length,) = struct.unpack(">H", self._read(2))
            elif length == 127:
                (length,) = struct.unpack(">Q", self._read(8))
            payload = self._read(length)  # server frames are not masked
            if opcode == 0x9:
                self._send(0xA, payload)
                continue
            if opcode == 0x8:
                raise ConnectionError("server sent close")
            if opcode in (0x1, 0x2):
                kind = opcode
            parts.append(payload)
            if first & 0x80:  # FIN
                data = b"".join(parts)
                return data.decode() if kind == 0x1 else data

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        header = bytes([0x80 | opcode])
        if n < 126:
            header += bytes([0x80 | n])
        elif n < 1 << 16:
            header += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            header += bytes([0x80 | 127]) + struct.pack(">Q", n)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(header + mask + masked)

    def send_json(self, message: dict[str, object]) -> None:
        self._send(0x1, json.dumps(message).encode())

    def advertised(self, count: int) -> dict[int, dict[str, object]]:
        """Read until ``count`` channels are advertised: channel id → channel."""
        channels: dict[int, dict[str, object]] = {}
        while len(channels) < count:
            message = self.receive()
            if isinstance(message, str):
                data = json.loads(message)
                if data["op"] == "advertise":
                    channels.update({c["id"]: c for c in data["channels"]})
        return channels

    def subscribe(self, channel_ids: list[int]) -> dict[int, int]:
        """Subscribe to each channel; subscription id → channel id."""
        subs = {i + 1: channel for i, channel in enumerate(channel_ids)}
        subscriptions = [{"id": s, "channelId": c} for s, c in subs.items()]
        self.send_json({"op": "subscribe", "subscriptions": subscriptions})
        return subs

    def close(self) -> None:
        self.sock.close()


def _wait_subscribed(view: LiveView, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not all(view.subscribers(t) for t in TOPICS):
        assert time.monotonic() < deadline, "the server did not register the subscriptions"
        time.sleep(0.01)


# ---------------------------------------------------------------- tests
def test_colourised_disparity_is_bright_near_and_dark_far() -> None:
    disparity = np.tile(np.linspace(0.01, 1.0, 32, dtype=np.float32), (4, 1))
    disparity[0, 0] = np.nan
    rgb = colourise_disparity(disparity)
    assert rgb.shape == (4, 32, 3) and rgb.dtype == np.uint8
    brightness = rgb.astype(int).sum(-1)
    assert brightness[1, -1] > brightness[1, 16] > brightness[1, 0]
    assert brightness[0, 0] == 0  # non-finite: black


@pytest.mark.parametrize("angle", [0.0, 0.3, np.pi - 1e-3, np.pi])
def test_quaternion_of_a_rotation_about_each_axis(angle: float) -> None:
    c, s = np.cos(angle), np.sin(angle)
    for axis, R in enumerate(
        [
            np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
        ]
    ):
        q = np.array(matrix_to_quaternion(R))
        expected = np.zeros(4)
        expected[axis], expected[3] = np.sin(angle / 2), np.cos(angle / 2)
        assert np.allclose(q, expected, atol=1e-6) or np.allclose(q, -expected, atol=1e-6)


def test_client_receives_every_channel_and_the_mcap_has_one_message_per_frame(
    networks: Networks, tmp_path: Path
) -> None:
    recording = tmp_path / "run.mcap"
    view = LiveView(port=0, mcap_path=recording, depth_budget=None)  # depth on every frame
    try:
        client = FoxgloveClient(view.port or 0)
        server_info = json.loads(str(client.receive()))
        assert server_info["op"] == "serverInfo"
        channels = client.advertised(len(TOPICS))
        assert sorted(str(c["topic"]) for c in channels.values()) == sorted(TOPICS)
        subs = client.subscribe(list(channels))
        _wait_subscribed(view)
        _run(networks, view)
        received: collections.Counter[str] = collections.Counter()
        while sum(received.values()) < FRAMES * len(TOPICS):
            message = client.receive()
            if isinstance(message, bytes) and message[0] == 0x01:  # message data
                (subscription,) = struct.unpack("<I", message[1:5])
                received[str(channels[subs[subscription]]["topic"])] += 1
        client.close()
    finally:
        view.close()
    assert received == {topic: FRAMES for topic in TOPICS}
    assert view.dropped == 0 and not view.errors
    assert _mcap_counts(recording) == {topic: FRAMES for topic in TOPICS}
    with recording.open("rb") as f:
        stats = [
            json.loads(m.data)
            for _, c, m in mcap_reader.make_reader(f).iter_messages(topics=["/covio/stats"])
        ]
    assert [s["frame"] for s in stats] == list(range(FRAMES))
    assert stats[-1]["adapted"] and stats[-1]["loss"] > 0 and stats[-1]["buffer_size"] >= 1


@pytest.mark.heavy
def test_no_client_and_a_stalled_client_leave_the_poses_bit_identical(
    networks: Networks,
) -> None:
    plain = _run(networks, None)
    with LiveView(port=0) as view:
        alone = _run(networks, view)
    with LiveView(port=0, message_backlog_size=4) as view:
        stalled = FoxgloveClient(view.port or 0)  # subscribes, then never reads again
        channels = stalled.advertised(len(TOPICS))
        stalled.subscribe(list(channels))
        _wait_subscribed(view)
        behind = _run(networks, view)
        stalled.close()
    assert np.array_equal(plain, alone)
    assert np.array_equal(plain, behind)


@pytest.mark.heavy
def test_with_nobody_watching_the_view_runs_no_depth_pass_and_a_late_client_sees_it_all(
    networks: Networks,
) -> None:
    with LiveView(port=0, depth_budget=None) as view:
        _run(networks, view)
        view.close()
        # every frame passed through the view, none needed a depth image or a message
        assert view.published == FRAMES and view.depth_images == 0 and not view.errors
        assert len(view._estimate_poses) == FRAMES  # the trajectory kept growing
    with LiveView(port=0, depth_budget=None) as view:
        client = FoxgloveClient(view.port or 0)
        channels = client.advertised(len(TOPICS))
        depth = [i for i, c in channels.items() if c["topic"] == "/covio/depth/image"]
        client.subscribe(depth)
        deadline = time.monotonic() + 10
        while not view.subscribers("/covio/depth/image"):
            assert time.monotonic() < deadline
            time.sleep(0.01)
        _run(networks, view)
        view.close()
        client.close()
        assert view.depth_images == FRAMES  # the depth topic has a subscriber


@pytest.mark.slow  # the async run spawns its learner process
def test_covio_adapt_and_run_async_record_an_mcap_file(
    networks: Networks, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    checkpoint = save_checkpoint(networks, tmp_path / "model")
    common = [SPEC, "--checkpoint", str(checkpoint), "--update-cycles", "1", "--no-weights"]
    for command, extra in (("adapt", ["--no-progress"]), ("run", ["--async", "--rate-hz", "20"])):
        recording = tmp_path / f"{command}.mcap"
        view = ["--out", str(tmp_path / command), "--viewer", "0", "--mcap", str(recording)]
        done = run_covio(capsys, command, *common, *extra, *view)
        assert done.returncode == 0, done.stderr
        assert "live view: ws://127.0.0.1:" in done.stdout
        counts = _mcap_counts(recording)
        # the depth pass keeps to its time budget: not necessarily every frame
        assert 1 <= counts.pop("/covio/depth/image") <= FRAMES, command
        assert counts == {t: FRAMES for t in TOPICS if t != "/covio/depth/image"}, command
