"""A live view of serve for the Foxglove app, and the same channels recorded to an MCAP file.

``serve --foxglove [PORT]`` starts the Foxglove SDK's WebSocket server (on loopback: reach it from another
computer through an SSH tunnel) and ``--record-mcap FILE`` writes an MCAP file; both carry the same
channels, all in the projected body frame ``s2p2_projected_body`` except the image:

=========================  ==========================================================================
``/s2p2/camera``           the camera image (JPEG, at most :data:`IMAGE_WIDTH` wide) with the path drawn
``/s2p2/path``             every path and stop serve published, as CDR nav_msgs/Path (schema ``ros2msg``):
                           byte for byte what ``--encoding ros2`` and ``--ros2`` send
``/s2p2/path_poses``       the path as foxglove.PosesInFrame
``/s2p2/costmap``          the safety costmap the path was checked against (foxglove.Grid, int8 cells:
                           0 free, 100 occupied, -1 unknown)
``/s2p2/latency``          every stage's time of the frame, in ms (JSON)
=========================  ==========================================================================

The planning loop only hands each frame over (:meth:`LiveView.offer`, which never blocks): a worker thread
draws, encodes and logs, and drops a frame when it is still busy with the last one, so the view can never
slow the planner. ``foxglove-sdk`` is an optional dependency (``pip install 's2p2-edge[viz]'``).
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import MissingDependencyError, UsageError
from .geometry import Extrinsics, GridSpec, Intrinsics, projection_matrix
from .messages import FRAME_ID, encode_ros_path
from .ros2 import MESSAGES

log = logging.getLogger(__name__)

#: The live image's width in pixels (a 1280x720 D415 frame is shown at 640x360).
IMAGE_WIDTH = 640
JPEG_QUALITY = 80
TOPICS = ("/s2p2/camera", "/s2p2/path", "/s2p2/path_poses", "/s2p2/costmap", "/s2p2/latency")
_ROS2MSG_TYPES = {"double": "float64", "float": "float32", "boolean": "bool"}


def ros2msg_definition(type_name: str) -> str:
    """The ``ros2msg`` text of a message type of :data:`s2p2_edge.ros2.MESSAGES` with every type it uses, as
    ROS 2 bags and MCAP files carry it: its fields, then each dependency after a line of 80 '=' and
    ``MSG: pkg/Name``."""

    def fields(name: str) -> str:
        lines = []
        for field, spec in MESSAGES[name]:
            base, _, rest = spec.partition("[")
            base = _ROS2MSG_TYPES.get(base, base).replace("/msg/", "/")
            lines.append(f"{base}{'[' + rest if rest else ''} {field}")
        return "\n".join(lines) + "\n"

    order: list[str] = []

    def visit(name: str) -> None:
        for _, spec in MESSAGES[name]:
            base = spec.partition("[")[0]
            if base in MESSAGES and base not in order:
                order.append(base)
                visit(base)

    visit(type_name)
    text = fields(type_name)
    for dep in order:
        text += "=" * 80 + f"\nMSG: {dep.replace('/msg/', '/')}\n" + fields(dep)
    return text


@dataclass
class _Item:
    image: np.ndarray
    intrinsics: Intrinsics
    extrinsics: Extrinsics | None
    stamp_ns: int
    points: np.ndarray  # (N, 3) the published path, projected body frame (empty: a stop)
    cells: np.ndarray | None
    grid: GridSpec | None  # set with cells (both from the costmap, or neither)
    stages_ms: dict


class LiveView:
    """The Foxglove channels of one serve run, on a WebSocket server (``port``) and/or an MCAP file."""

    def __init__(self, port: int | None = None, mcap_path: str | Path | None = None) -> None:
        try:
            import foxglove
            from foxglove import channels
        except ImportError:
            raise MissingDependencyError(
                "--foxglove and --record-mcap need the foxglove-sdk package; install it "
                "with: pip install 's2p2-edge[viz]'"
            ) from None
        if port is None and mcap_path is None:
            raise ValueError("a live view needs a port or an MCAP file")
        self.context = foxglove.Context()
        self.server = self.writer = None
        if mcap_path is not None:
            try:
                self.writer = foxglove.open_mcap(str(mcap_path), context=self.context)
            except Exception as err:  # noqa: BLE001 - the SDK raises its own error type for a file it cannot create
                raise UsageError(f"--record-mcap {mcap_path}: cannot write it ({err})") from None
        if port is not None:
            try:
                self.server = foxglove.start_server(name="s2p2-edge", host="127.0.0.1", port=port, context=self.context)
            except Exception as err:  # noqa: BLE001 - e.g. the port is taken
                if self.writer is not None:
                    self.writer.close()
                raise UsageError(f"--foxglove {port}: cannot listen on 127.0.0.1:{port} ({err})") from None
        schema = foxglove.Schema(
            name="nav_msgs/msg/Path", encoding="ros2msg", data=ros2msg_definition("nav_msgs/msg/Path").encode()
        )
        self.camera = channels.CompressedImageChannel(TOPICS[0], context=self.context)
        self.path = foxglove.Channel(TOPICS[1], schema=schema, message_encoding="cdr", context=self.context)
        self.poses = channels.PosesInFrameChannel(TOPICS[2], context=self.context)
        self.costmap = channels.GridChannel(TOPICS[3], context=self.context)
        self.latency = foxglove.Channel(TOPICS[4], message_encoding="json", context=self.context)
        self.dropped = 0
        self.logged = 0
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    def offer(self, frame, msg, extrinsics, safety_map, stages_ms: dict) -> None:
        """Hand one planned frame and the PathMessage published for it over; never blocks (a frame is dropped
        while the last one is being drawn)."""
        costmap = getattr(safety_map, "costmap", None)
        points = msg.points if msg.valid else np.zeros((0, 3))
        item = _Item(
            frame.image,
            frame.intrinsics,
            extrinsics,
            msg.capture_ns,
            np.asarray(points, dtype=np.float64).reshape(-1, 3),
            None if costmap is None else costmap.cells,
            None if costmap is None else costmap.grid,
            dict(stages_ms),
        )
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._lock:
                self.dropped += 1

    def record_path(self, msg, cdr: bytes | None = None) -> None:
        """Log one published path or stop on ``/s2p2/path`` now (``cdr``: its nav_msgs/Path bytes when the
        caller has them); cheap, so every one is kept, stops from the watchdog included."""
        try:
            self.path.log(cdr if cdr is not None else encode_ros_path(msg), log_time=msg.capture_ns)
        except Exception:  # noqa: BLE001 - the view must never take serve down
            log.exception("the live view could not log a path")

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                self._log(item)
                with self._lock:
                    self.logged += 1
            except Exception:  # noqa: BLE001 - the view must never take serve down; say so and go on
                log.exception("the live view could not log a frame")

    def _log(self, item: _Item) -> None:
        from foxglove import messages as m

        stamp = m.Timestamp(sec=item.stamp_ns // 1_000_000_000, nsec=item.stamp_ns % 1_000_000_000)
        self.camera.log(
            m.CompressedImage(timestamp=stamp, frame_id="s2p2_camera", format="jpeg", data=self._picture(item)),
            log_time=item.stamp_ns,
        )
        poses = []
        for i, (x, y, z) in enumerate(item.points):
            nxt = item.points[i + 1] if i + 1 < len(item.points) else None
            yaw = float(np.arctan2(nxt[1] - y, nxt[0] - x)) if nxt is not None else 0.0
            poses.append(
                m.Pose(
                    position=m.Vector3(x=float(x), y=float(y), z=float(z)),
                    orientation=m.Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))),
                )
            )
        self.poses.log(m.PosesInFrame(timestamp=stamp, frame_id=FRAME_ID, poses=poses), log_time=item.stamp_ns)
        if item.cells is not None:
            g = item.grid
            assert g is not None  # set with cells
            cells = np.ascontiguousarray(item.cells.T.astype(np.int8))  # rows of the Grid run along y
            self.costmap.log(
                m.Grid(
                    timestamp=stamp,
                    frame_id=FRAME_ID,
                    pose=m.Pose(
                        position=m.Vector3(x=g.x_min, y=g.y_min, z=0.0),
                        orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                    column_count=g.rows,
                    cell_size=m.Vector2(x=g.resolution, y=g.resolution),
                    row_stride=g.rows,
                    cell_stride=1,
                    fields=[m.PackedElementField(name="cost", offset=0, type=m.PackedElementFieldNumericType.Int8)],
                    data=cells.tobytes(),
                ),
                log_time=item.stamp_ns,
            )
        self.latency.log({"stages_ms": item.stages_ms, "valid": bool(len(item.points))}, log_time=item.stamp_ns)

    def _picture(self, item: _Item) -> bytes:
        h, w = item.image.shape[:2]
        scale = min(1.0, IMAGE_WIDTH / w)
        img = (
            cv2.resize(item.image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
            if scale < 1.0
            else item.image.copy()
        )
        if len(item.points) and item.extrinsics is not None:
            P = projection_matrix(item.intrinsics, item.extrinsics)
            homog = np.c_[item.points, np.ones(len(item.points))] @ P.T
            ahead = homog[:, 2] > 1e-3
            uv = homog[ahead, :2] / homog[ahead, 2:3] * scale
            if len(uv) >= 2 and np.isfinite(uv).all() and np.abs(uv).max() < 1e5:
                cv2.polylines(img, [uv.round().astype(np.int32)], False, (0, 255, 0), 2, cv2.LINE_AA)
        ok, jpeg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return jpeg.tobytes()

    def close(self) -> None:
        """Log what is queued, then stop the server and finish the MCAP file."""
        try:
            self._queue.put(None, timeout=5.0)
        except queue.Full:
            log.warning("the live view's worker did not finish its last frame")
        self._thread.join(timeout=5.0)
        with self._lock:
            logged, dropped = self.logged, self.dropped
        log.info("live view: %d frames drawn, %d dropped while the last was being drawn", logged, dropped)
        if self.server is not None:
            self.server.stop()
        if self.writer is not None:
            self.writer.close()
