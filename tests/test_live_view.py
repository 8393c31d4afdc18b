"""serve's live view (s2p2_edge.live_view): the MCAP file read back with independent readers (mcap, protobuf,
rosbags, OpenCV), and the Foxglove WebSocket server with a small client on loopback."""

import json
import struct
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the viz extra (foxglove-sdk) is not installed")

from s2p2_edge.live_view import TOPICS, ros2msg_definition  # noqa: E402
from s2p2_edge.messages import decode_ros_path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def test_the_path_schema_is_ros2msg_that_rosbags_reads():
    rosbags = pytest.importorskip("rosbags.typesys")
    text = ros2msg_definition("nav_msgs/msg/Path")
    assert text.startswith("std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n")
    assert "\nMSG: geometry_msgs/Point\nfloat64 x\n" in text and "=" * 80 in text
    types = rosbags.get_types_from_msg(text.split("=" * 80)[0], "nav_msgs/msg/Path")
    assert list(types) == ["nav_msgs/msg/Path"]


def _read_mcap(path: Path) -> dict:
    from mcap.reader import make_reader

    found = defaultdict(list)
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            found[channel.topic].append((schema, channel, message))
    return found


def _protobuf(schema, data: bytes):
    """Decode a foxglove protobuf message from the schema the file carries (a FileDescriptorSet)."""
    pytest.importorskip("google.protobuf")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cls.FromString(data)


def test_serve_records_every_channel_to_mcap(tmp_path, controller):
    """serve --encoding ros2 --record-mcap: the file's /s2p2/path messages are byte for byte the CDR paths the
    controller received; the image is a JPEG with the path drawn, the costmap a Grid of the safety map's size,
    the latency every stage."""
    cv2 = pytest.importorskip("cv2")
    from zenoh_peer import serve

    mcap = tmp_path / "run.mcap"
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--goal",
        "3,0.5,0",
        "--frames",
        25,
        "--encoding",
        "ros2",
        "--record-mcap",
        mcap,
    )
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-2000:]
    found = _read_mcap(mcap)
    assert set(TOPICS) <= set(found)
    paths = found["/s2p2/path"]
    assert len(paths) >= 25  # every path of the 25 frames, and any stop the watchdog sent
    schema, channel, _ = paths[0]
    assert (channel.message_encoding, schema.name, schema.encoding) == ("cdr", "nav_msgs/msg/Path", "ros2msg")
    assert schema.data.decode() == ros2msg_definition("nav_msgs/msg/Path")
    published = {data for _, data in controller.cdr}
    assert {m.data for _, _, m in paths} <= published  # exactly what serve published
    assert any(len(decode_ros_path(m.data)[2]) == 25 for _, _, m in paths)

    schema, _, message = found["/s2p2/camera"][-1]
    image = _protobuf(schema, message.data)
    picture = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert image.format == "jpeg" and picture.shape[1] <= 640
    green = (picture[..., 1] > 200) & (picture[..., 0] < 80) & (picture[..., 2] < 80)
    assert green.sum() > 50  # the path, drawn
    schema, _, message = found["/s2p2/costmap"][-1]
    grid = _protobuf(schema, message.data)
    from s2p2_edge.safety import SAFETY_COSTMAP

    rows, cols = SAFETY_COSTMAP.grid.shape  # rows along x: the Grid's columns
    assert grid.frame_id == "s2p2_projected_body" and grid.column_count == rows and len(grid.data) == rows * cols
    assert grid.pose.position.x == pytest.approx(SAFETY_COSTMAP.grid.x_min)
    cells = np.frombuffer(grid.data, np.int8)
    assert set(np.unique(cells)) <= {-1, 0, 100} and (cells == 0).any()
    schema, _, message = found["/s2p2/path_poses"][-1]
    assert len(_protobuf(schema, message.data).poses) in (0, 25)
    latency = json.loads(found["/s2p2/latency"][-1][2].data)
    assert {"inference", "safety_check", "end_to_end"} <= set(latency["stages_ms"])


def test_the_foxglove_server_streams_to_a_client_on_loopback(controller):
    ws_client = pytest.importorskip("websockets.sync.client")
    from zenoh_peer import free_port, serve

    port = free_port()
    proc = serve(
        controller.port,
        "--camera",
        "synthetic:3",
        "--goal",
        "3,0,0",
        "--realtime",
        "--fps",
        10,
        "--frames",
        600,
        "--foxglove",
        port,
    )
    try:
        deadline = time.monotonic() + 60
        while True:  # the server starts with serve
            try:
                ws = ws_client.connect(
                    f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=2
                )
                break
            except OSError:
                assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()[-2000:]
                time.sleep(0.2)
        with ws:
            channels = {}
            while set(channels) != set(TOPICS):
                msg = json.loads(ws.recv(timeout=10))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            path_id = channels["/s2p2/path"]["id"]
            assert channels["/s2p2/path"]["encoding"] == "cdr"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": path_id}]}))
            got = []
            while len(got) < 5:
                data = ws.recv(timeout=10)
                if isinstance(data, bytes) and data[0] == 1:  # message data: opcode, subscription, log time
                    sub, _ = struct.unpack_from("<IQ", data, 1)
                    assert sub == 1
                    got.append(decode_ros_path(data[13:]))
            assert any(len(points) == 25 for _, _, points in got)
    finally:
        proc.terminate()
        proc.communicate(timeout=30)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--foxglove", "0"], "port"),
        (["--foxglove", "http"], "port"),
        (["--record-mcap", "/nonexistent/x.mcap"], "does not exist"),
    ],
)
def test_live_view_mistakes_are_one_line(args, fragment):
    r = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "serve", "--camera", "synthetic", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and fragment in r.stderr, r.stderr


def test_an_existing_mcap_file_is_not_overwritten(tmp_path):
    target = tmp_path / "keep.mcap"
    target.write_bytes(b"precious")
    r = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", "serve", "--camera", "synthetic", "--record-mcap", str(target)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert r.returncode == 2 and "exists" in r.stderr and target.read_bytes() == b"precious"


def test_the_costmap_grid_is_laid_out_as_foxglove_reads_it(tmp_path):
    """Foxglove's Grid: columns along the grid's x (here: forward), rows along its y (left), origin the corner
    cell; a cell occupied at (x index 5, y index 20) must come back there, and a stop is logged too."""
    from types import SimpleNamespace as S

    from s2p2_edge.geometry import OCCUPIED, Extrinsics, GridSpec, Intrinsics
    from s2p2_edge.live_view import LiveView
    from s2p2_edge.messages import PathMessage
    from s2p2_edge.ppg.costmap import Costmap

    grid = GridSpec(x_min=-1.0, y_min=-5.0, rows=110, cols=100, resolution=0.1)
    cells = np.zeros(grid.shape, np.int8)
    cells[5, 20] = OCCUPIED
    costmap = Costmap(grid, cells)
    intr = Intrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
    frame = S(image=np.zeros((48, 64, 3), np.uint8), intrinsics=intr)
    msg = PathMessage(
        seq=1,
        capture_ns=5,
        publish_ns=0,
        goal=(3.0, 0.0, 0.0),
        valid=True,
        reason="",
        model="m",
        points=np.array([(0.2 * i, 0.0, 0.0) for i in range(1, 26)], np.float32),
    )
    stop = PathMessage(seq=2, capture_ns=6, publish_ns=0, goal=(3.0, 0.0, 0.0), valid=False, reason="stop", model="m")
    view = LiveView(None, tmp_path / "g.mcap")
    view.offer(frame, msg, Extrinsics(height=0.5, pitch=0.2, roll=0.0), S(costmap=costmap), {"inference": 1.0})
    view.record_path(msg)
    view.record_path(stop)
    view.close()
    found = _read_mcap(tmp_path / "g.mcap")
    schema, _, message = found["/s2p2/costmap"][0]
    g = _protobuf(schema, message.data)
    assert g.column_count == grid.rows and g.row_stride == grid.rows and g.cell_stride == 1
    back = np.frombuffer(g.data, np.int8).reshape(-1, g.column_count).T  # (x index, y index)
    assert np.array_equal(back, cells)
    assert (g.pose.position.x, g.pose.position.y) == pytest.approx((grid.x_min, grid.y_min))
    assert [len(decode_ros_path(m.data)[2]) for _, _, m in found["/s2p2/path"]] == [25, 0]
