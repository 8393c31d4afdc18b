"""Per-frame stage timing in a fixed-size ring buffer, with latency summaries and optional JSON lines.

A :class:`FrameProfiler` keeps the stage durations of the last ``capacity`` frames (any stage
names: capture wait, preprocess, inference, decode, safety, serialise, publish, end_to_end, ...)
in preallocated arrays, so a run of days uses the same memory as a run of seconds. Durations
are seconds measured on :func:`time.perf_counter` (a monotonic clock); summaries are in
milliseconds. Each recorded frame can also be written as one JSON line to a file::

    with FrameProfiler(capacity=1024, jsonl_path="frames.jsonl") as prof:
        for frame in frames:
            with prof.frame() as timer:
                with timer.stage("preprocess"):
                    ...
                with timer.stage("inference"):
                    ...
        print(prof.summary()["inference"]["p99_ms"])

Thread safety: one thread records while others read. serve records on its main thread and reads
(:meth:`FrameProfiler.summary`, :meth:`FrameProfiler.throughput`) on the watchdog and zenoh
threads; a lock guards the ring, so a reader never sees the stage table change size under it or a
frame half written, and every summary is one consistent snapshot. :meth:`FrameProfiler.record`
holds the lock only for its few array writes; readers copy under the lock and compute outside it.

Nothing here knows about models or benchmarks; bench and serve both build on it.
"""

from __future__ import annotations

import json
import math
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

import numpy as np

from .errors import UsageError

#: The percentiles every summary reports.
PERCENTILES = (50, 90, 95, 99)
#: Distinct stage names a profiler accepts, so memory stays bounded even if names were generated.
MAX_STAGES = 64


def summarise(seconds: np.ndarray | list[float]) -> dict:
    """Latency figures of a sample of durations in seconds, as milliseconds.

    Returns ``count``, ``mean_ms``, ``min_ms``, ``p50_ms``, ``p90_ms``, ``p95_ms``, ``p99_ms``,
    ``max_ms`` and ``fps`` (1 / mean duration: the rate this stage alone would sustain).
    NaNs (frames without the stage) are left out; an empty sample gives count 0 and None figures.
    """
    values = np.asarray(seconds, dtype=np.float64)
    values = values[np.isfinite(values)]
    keys = ["mean_ms", "min_ms"] + [f"p{p}_ms" for p in PERCENTILES] + ["max_ms", "fps"]
    if values.size == 0:
        return {"count": 0, **{k: None for k in keys}}
    ms = values * 1e3
    out = {"count": int(values.size), "mean_ms": float(ms.mean()), "min_ms": float(ms.min())}
    for p, value in zip(PERCENTILES, np.percentile(ms, PERCENTILES)):
        out[f"p{p}_ms"] = float(value)
    out["max_ms"] = float(ms.max())
    mean_s = float(values.mean())
    out["fps"] = 1.0 / mean_s if mean_s > 0 else math.inf
    return out


class FrameTimer:
    """The stage durations of one frame, filled by :meth:`stage` blocks or :meth:`add`."""

    def __init__(self) -> None:
        self.durations: dict[str, float] = {}
        self.start = time.perf_counter()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the block as stage ``name`` (added to any time already recorded under that name)."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t)

    def add(self, name: str, seconds: float) -> None:
        self.durations[name] = self.durations.get(name, 0.0) + float(seconds)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start


class FrameProfiler:
    """Stage durations of the most recent ``capacity`` frames, and their summary.

    ``record(durations)`` stores one frame; older frames are overwritten once the ring is full
    (``total`` still counts every frame ever recorded). With ``jsonl_path`` (or an open
    ``jsonl_stream``) each frame is also written as ``{"frame": i, "t": s, "stages_ms": {...}}``,
    where ``t`` is seconds since the profiler started on the monotonic clock.

    Safe to :meth:`record` from one thread while others call the reading methods (see the module
    docstring); recording from several threads at once is safe too, though frame numbers then
    follow the order the lock was taken in.
    """

    def __init__(
        self,
        capacity: int = 1024,
        jsonl_path: str | Path | None = None,
        jsonl_stream: IO[str] | None = None,
        extra: dict | None = None,
    ) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = int(capacity)
        self._lock = threading.Lock()  # guards _stages, _stamps, _next and total
        self._io_lock = threading.Lock()  # guards the JSON stream (written outside _lock, closed by close())
        self._stages: dict[str, np.ndarray] = {}
        self._stamps = np.full(self.capacity, np.nan)  # perf_counter time each frame was recorded
        self._next = 0  # ring slot the next frame goes to
        self.total = 0
        self._t0 = time.perf_counter()
        self._extra = dict(extra or {})  # fields added to every JSON line (e.g. the run's name)
        self._owns_stream = False
        self._stream = jsonl_stream
        if jsonl_path is not None:
            path = Path(jsonl_path)
            if not path.parent.is_dir():
                raise UsageError(f"folder {path.parent} does not exist (for {path})")
            self._stream = open(path, "w", encoding="utf-8")
            self._owns_stream = True

    # -- recording ---------------------------------------------------------

    def record(self, durations: dict[str, float], **fields) -> int:
        """Store one frame's stage durations (seconds); returns its frame number (0-based, over all time).

        Keyword ``fields`` (JSON-serialisable) go only into that frame's JSON line.
        """
        now = time.perf_counter()
        with self._lock:
            slot = self._next
            for array in self._stages.values():
                array[slot] = np.nan
            for name, seconds in durations.items():
                self._column(name)[slot] = float(seconds)
            self._stamps[slot] = now
            index = self.total
            self.total += 1
            self._next = (slot + 1) % self.capacity
        if self._stream is not None:
            line = {
                "frame": index,
                "t": round(now - self._t0, 6),
                "stages_ms": {k: round(float(v) * 1e3, 4) for k, v in durations.items()},
                **self._extra,
                **fields,
            }
            text = json.dumps(line) + "\n"
            with self._io_lock:
                if self._stream is not None:  # close() may have run meanwhile
                    self._stream.write(text)
                    self._stream.flush()
        return index

    @contextmanager
    def frame(self, **fields) -> Iterator[FrameTimer]:
        """Time one frame's stages in a block; recorded on leaving it, with ``end_to_end`` added
        (the block's duration) unless the block recorded that stage itself."""
        timer = FrameTimer()
        yield timer
        if "end_to_end" not in timer.durations:
            timer.add("end_to_end", timer.elapsed())
        self.record(timer.durations, **fields)

    def _column(self, name: str) -> np.ndarray:
        """The ring column of ``name``, added on first use (call with ``_lock`` held)."""
        if name not in self._stages:
            if len(self._stages) >= MAX_STAGES:
                raise ValueError(f"more than {MAX_STAGES} distinct stage names; stage names must be fixed labels")
            self._stages[name] = np.full(self.capacity, np.nan)
        return self._stages[name]

    # -- reading -------------------------------------------------------------

    def __len__(self) -> int:
        """Frames currently held (at most ``capacity``)."""
        return min(self.total, self.capacity)

    @property
    def stages(self) -> list[str]:
        with self._lock:
            return list(self._stages)

    @property
    def nbytes(self) -> int:
        """Memory the ring holds; fixed once every stage name has been seen."""
        with self._lock:
            return int(self._stamps.nbytes + sum(a.nbytes for a in self._stages.values()))

    def _order(self) -> np.ndarray:
        """Ring slots oldest first (call with ``_lock`` held)."""
        n = min(self.total, self.capacity)
        if self.total <= self.capacity:
            return np.arange(n)
        return (np.arange(n) + self._next) % self.capacity

    def values(self, stage: str) -> np.ndarray:
        """Durations (seconds) of ``stage`` over the held frames, oldest first; NaN where a frame lacked it."""
        with self._lock:
            order = self._order()
            column = self._stages.get(stage)
            return np.full(len(order), np.nan) if column is None else column[order]  # fancy indexing copies

    def stamps(self) -> np.ndarray:
        """When each held frame was recorded (perf_counter seconds), oldest first."""
        with self._lock:
            return self._stamps[self._order()]

    def throughput(self) -> float | None:
        """Frames per second actually recorded over the held window (None with fewer than 2 frames)."""
        stamps = self.stamps()
        if stamps.size < 2 or stamps[-1] <= stamps[0]:
            return None
        return (stamps.size - 1) / float(stamps[-1] - stamps[0])

    def summary(self) -> dict[str, dict]:
        """:func:`summarise` of every stage over the held frames, in the order stages first appeared.

        One consistent snapshot: the columns are copied under the lock, the figures computed outside it.
        """
        with self._lock:
            order = self._order()
            snapshot = [(name, column[order]) for name, column in self._stages.items()]
        return {name: summarise(values) for name, values in snapshot}

    # -- lifetime ------------------------------------------------------------

    def close(self) -> None:
        with self._io_lock:
            if self._owns_stream and self._stream is not None:
                self._stream.close()
            self._stream = None

    def __enter__(self) -> "FrameProfiler":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
