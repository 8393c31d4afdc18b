"""Long serve runs whose memory stays flat (`make test-long`; kept out of the default run): 20,000 small synthetic
frames (~3 minutes), and 20,000 real 1280x720 D415 frames looped from a recording made at test time from the
GMRPD frames (skipped without them; ~35 minutes here)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


@pytest.mark.long
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc to read memory")
def test_twenty_thousand_frames_with_flat_memory(tmp_path):
    flat_memory(tmp_path, ["--camera", "synthetic:1", "--width", "96", "--height", "64"])


@pytest.mark.long
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc to read memory")
def test_twenty_thousand_real_frames_with_flat_memory(tmp_path, gmrpd):
    recording = tmp_path / "real.db3"
    # the three frames ten times over (140 MB): a loop reopens the playback at every end, and each reopening
    # costs a few hundred ms (the SDK's end of stream), which a 3-frame loop would pay every third frame
    made = subprocess.run(
        [
            sys.executable,
            "-m",
            "s2p2_edge",
            "record",
            "--camera",
            f"dir:{gmrpd}",
            "--loop",
            "--frames",
            "30",
            "--out",
            str(recording),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert made.returncode == 0, made.stderr
    # a generous deadline: every frame is planned even when the machine is busy (memory is the subject here; a
    # frame older than the deadline is published invalid without being planned, by design)
    flat_memory(tmp_path, ["--camera", f"file:{recording}", "--loop", "--deadline", "2"])


def flat_memory(tmp_path, camera: list[str], frames: int = 20000) -> None:
    profile = tmp_path / "profile.jsonl"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "s2p2_edge",
            "serve",
            *camera,
            "--frames",
            str(frames),
            "--goal",
            "3,0,0",
            "--robot",
            "longrun",
            "--profile-out",
            str(profile),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ),
    )
    samples = []  # (frames done, RSS MB)
    try:
        while proc.poll() is None:
            time.sleep(2.0)
            if proc.poll() is None and profile.exists():
                done = sum(1 for _ in open(profile))
                samples.append((done, rss_mb(proc.pid)))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.wait(timeout=30) == 0, proc.stderr.read()[-2000:]
    (tmp_path / "rss.txt").write_text("\n".join(f"{d} {mb:.1f}" for d, mb in samples))
    assert sum(1 for _ in open(profile)) == frames
    warm = np.array([(done, mb) for done, mb in samples if done >= frames // 4])
    assert len(warm) >= 10
    # After warm-up the memory may swing with the scenes the synthetic world builds (tens of MB), but it
    # must not grow with the number of frames: the fitted trend stays under 10 MB per 10,000 frames and the
    # last quarter's median is within 20 MB of the second quarter's.
    slope = np.polyfit(warm[:, 0], warm[:, 1], 1)[0] * 10000
    quarter = len(warm) // 3
    drift = np.median(warm[-quarter:, 1]) - np.median(warm[:quarter, 1])
    assert slope < 10.0 and drift < 20.0, (slope, drift, samples)
