"""FrameProfiler under threads: one thread records (serve's main loop), others read (watchdog, zenoh).

Issue 12: summary() iterated the stage dict while record() added a stage seen for the first time
('fallback', 'route'), so the reading thread died of 'dictionary changed size during iteration'.
"""

import sys
import threading
import time

import numpy as np

from s2p2_edge.profiling import MAX_STAGES, FrameProfiler

TRIALS = 10
TIME_BOUND_S = 4.0


def _hammer(trial_profiler, readers: int = 2) -> list[BaseException]:
    """One writer adding a new stage name every frame while ``readers`` threads read; the readers' errors."""
    prof = trial_profiler
    errors: list[BaseException] = []
    done = threading.Event()

    def read() -> None:
        try:
            while not done.is_set():
                summary = prof.summary()
                # 'a' and 'b' are recorded together in every frame: a consistent snapshot counts both alike
                if "a" in summary and "b" in summary and summary["a"]["count"] != summary["b"]["count"]:
                    raise AssertionError(f"torn summary: a {summary['a']['count']} vs b {summary['b']['count']}")
                prof.throughput()
                prof.values("a")
                prof.stamps()
                _ = prof.stages
        except BaseException as err:  # noqa: BLE001 - the test reports whatever killed the reader
            errors.append(err)

    threads = [threading.Thread(target=read, daemon=True) for _ in range(readers)]
    for t in threads:
        t.start()
    try:
        for i in range(MAX_STAGES - 2):
            prof.record({"a": 0.001, "b": 0.002, f"stage{i}": 0.003})
            time.sleep(0)  # let the readers in between frames too
    finally:
        done.set()
        for t in threads:
            t.join(timeout=5.0)
    assert not any(t.is_alive() for t in threads)
    return errors


def test_summary_while_recording_new_stages_from_another_thread():
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: contention within a few trials
    try:
        t0 = time.monotonic()
        trials = 0
        errors: list[BaseException] = []
        while trials < TRIALS and time.monotonic() - t0 < TIME_BOUND_S:
            prof = FrameProfiler(capacity=256)
            errors += _hammer(prof)
            trials += 1
            assert prof.total == MAX_STAGES - 2
            assert len(prof.stages) == MAX_STAGES
    finally:
        sys.setswitchinterval(old)
    assert not errors, f"{len(errors)} reader failures in {trials} trials, first: {errors[0]!r}"
    summary = prof.summary()
    assert summary["a"]["count"] == summary["b"]["count"] == MAX_STAGES - 2
    assert all(summary[f"stage{i}"]["count"] == 1 for i in range(MAX_STAGES - 2))


def test_json_lines_and_close_from_another_thread(tmp_path):
    """close() while frames are still being recorded: no write to a closed file, every line whole."""
    out = tmp_path / "frames.jsonl"
    prof = FrameProfiler(capacity=8, jsonl_path=out)
    errors: list[BaseException] = []

    def write() -> None:
        try:
            for _ in range(2000):
                prof.record({"end_to_end": 0.01})
        except BaseException as err:  # noqa: BLE001
            errors.append(err)

    t = threading.Thread(target=write)
    t.start()
    time.sleep(0.01)
    prof.close()
    t.join(timeout=10.0)
    assert not errors, repr(errors[0])
    lines = out.read_text().splitlines()
    assert all(line.startswith("{") and line.endswith("}") for line in lines)
    assert prof.total == 2000 and np.isfinite(prof.values("end_to_end")).all()


def test_record_stays_cheap():
    prof = FrameProfiler(capacity=1024)
    durations = {name: 0.001 for name in ("capture", "preprocess", "inference", "decode", "safety", "end_to_end")}
    t0 = time.perf_counter()
    for _ in range(2000):
        prof.record(durations)
    per_frame = (time.perf_counter() - t0) / 2000
    assert per_frame < 1e-3, f"record took {per_frame * 1e6:.0f} us per frame"
