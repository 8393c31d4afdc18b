"""Progress lines for long jobs, on stderr so stdout stays clean for results."""

from __future__ import annotations

import sys
import time


class Progress:
    """``job: 120/300 frames (40%), 35.2/s, eta 5 s``, at most every ``interval_s``.

    On a terminal the line is rewritten in place; in a log each update is a new line
    (less often). ``total`` may be None for open-ended jobs.
    """

    def __init__(
        self, job: str, total: int | None = None, unit: str = "frames", stream=None, interval_s: float | None = None
    ) -> None:
        self.job, self.total, self.unit = job, total, unit
        self.stream = stream or sys.stderr
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval_s = interval_s if interval_s is not None else (0.2 if self._tty else 5.0)
        self.count = 0
        self.status = ""  # shown after the counts, e.g. running loss terms
        self._start = time.monotonic()
        self._last = -float("inf")

    def update(self, n: int = 1, status: str | None = None) -> None:
        self.count += n
        if status is not None:
            self.status = status
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self._last = now
            self._emit(final=False)

    def close(self) -> None:
        self._emit(final=True)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def line(self) -> str:
        elapsed = max(time.monotonic() - self._start, 1e-9)
        rate = self.count / elapsed
        if self.total:
            text = f"{self.job}: {self.count}/{self.total} {self.unit} ({100.0 * self.count / self.total:.0f}%)"
            if rate > 0 and self.count < self.total:
                text += f", {rate:.1f}/s, eta {(self.total - self.count) / rate:.0f} s"
            else:
                text += f", {rate:.1f}/s, {elapsed:.1f} s"
        else:
            text = f"{self.job}: {self.count} {self.unit}, {rate:.1f}/s, {elapsed:.1f} s"
        return f"{text}, {self.status}" if self.status else text

    def _emit(self, final: bool) -> None:
        if self._tty:
            self.stream.write("\r" + self.line() + ("\n" if final else ""))
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()
