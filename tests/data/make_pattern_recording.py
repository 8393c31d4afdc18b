"""Writes pattern_64x48.db3, the RealSense recording committed for the tests.

Run from the repository root: ``.venv/bin/python tests/data/make_pattern_recording.py``. The content is a
formula (see ``pattern``), so the tests check the file frame by frame without reading this script's output
any other way, and a change in how librealsense writes or plays files shows up as a test failure.
"""

from pathlib import Path

import numpy as np

from s2p2_edge.frame import Frame
from s2p2_edge.geometry import Intrinsics
from s2p2_edge.sources.realsense import RealSenseRecorder

FRAMES = 5
INTRINSICS = Intrinsics(width=64, height=48, fx=55.5, fy=56.25, cx=31.75, cy=23.5)
T0_NS = 1_700_000_000_000_000_000  # capture time of frame 0, host clock
PERIOD_NS = 33_333_333


def pattern(i: int) -> tuple[np.ndarray, np.ndarray]:
    """BGR image and raw depth (millimetres) of frame ``i``."""
    v, u = np.mgrid[0:INTRINSICS.height, 0:INTRINSICS.width]
    raw = (500 + 10 * u + 100 * v + i).astype(np.uint16)
    raw[:, :3] = 0  # an invalid band at the left, as a D415 has
    raw[20:23, 30:34] = 0  # and a hole
    image = np.stack([u * 4, v * 5, np.full_like(u, 40 * i)], axis=-1).astype(np.uint8)
    return image, raw


def main() -> None:
    out = Path(__file__).with_name("pattern_64x48.db3")
    with RealSenseRecorder(out, fps=30, depth_scale=0.001) as rec:
        for i in range(FRAMES):
            image, raw = pattern(i)
            rec.write(Frame(image=image, depth=raw.astype(np.float32) * np.float32(0.001), intrinsics=INTRINSICS,
                            timestamp_ns=T0_NS + i * PERIOD_NS, seq=i))
    print(f"wrote {out} ({out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
