"""The camera's mounting above the ground (height, pitch, roll): calibrated once, or tracked cheaply.

A camera fixed to a wheelchair keeps its mounting; fitting the ground plane to every frame (what a frame
without a known mounting otherwise costs: tens of milliseconds on a 1280x720 frame) re-measures a
constant. Two ways not to:

* :func:`calibrate` fits the ground on many frames and takes the median, with its spread: what
  ``s2p2-edge calibrate`` writes as ``mount = "HEIGHT,PITCH,ROLL"`` into serve's TOML file, after which
  serve fits nothing.
* :class:`MountTracker` is what serve and bench use when no mounting is given: one full fit on the first
  frame that shows ground, then, on every frame, a check of a few hundred of its pixels against that
  estimate (a plane fitted to those near it must lie within 0.6 degrees and 1 cm of it). A frame the
  estimate fits is planned with it; one it does not fit (a ramp, a knock, another camera) is planned with
  its own ground, fitted on a few thousand pixels there and then, and a few such frames in a row whose
  grounds agree replace the estimate. Every ``refit_every`` frames a refit on a worker thread refines
  the estimate. A frame with almost no depth has no mounting (:class:`GeometryError`): serve publishes
  no path for it.

Angles are radians in code, degrees only where people read them (the CLI, the TOML line).
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import cast

import numpy as np

from .errors import UsageError
from .frame import Frame
from .geometry import (
    Extrinsics,
    GeometryError,
    GroundPlane,
    fit_ground_plane,
    ground_normal_from_extrinsics,
    pixels_to_points,
    valid_depth,
)
from .planner import frame_mounting, processing_frame

log = logging.getLogger(__name__)

#: Ground farther than this (metres) is left out of the check and the refits, as the full fit leaves it out:
#: the D415's depth error grows with the square of the distance.
GROUND_RANGE_M = 6.0


@dataclass(frozen=True)
class TrackerConfig:
    """How :class:`MountTracker` follows the ground (frames, pixels, metres, degrees)."""

    check_pixels: int = 300  # lower-half pixels of every frame tested against the estimate
    band_m: float = 0.08  # the check fits a plane to the tested points within this of the estimate
    min_band_points: int = 40  # fewer of them: the estimate does not fit this frame
    max_tilt_deg: float = 0.6  # the check's plane tilted further from the estimate: it does not fit ...
    max_offset_m: float = 0.01  # ... nor offset further (300 points on a D415's ground: 0.4 deg, 0.5 cm at p95)
    refit_pixels: int = 4000  # pixels drawn from the lower half for a refit (those with depth are used)
    refit_every: int = 30  # frames between refits that refine the estimate (one second at 30 fps)
    smoothing: float = 0.3  # weight of one refining refit in the estimate
    agree_frames: int = 3  # this many frames in a row that the estimate does not fit, whose own grounds agree
    #                        (within max_tilt_deg and max_offset_m of the last): that ground replaces it
    min_depth_share: float = 0.2  # fewer of the check's lower-half pixels with depth: the frame has no mounting
    threshold_m: float = 0.03  # a refit's inlier bound (the full fit's)

    def __post_init__(self) -> None:
        if (
            min(self.check_pixels, self.min_band_points, self.refit_every, self.agree_frames) < 1
            or self.refit_pixels < 50
            or self.min_band_points > self.check_pixels
        ):
            raise ValueError(
                "check_pixels, min_band_points (<= check_pixels), refit_every and agree_frames >= 1, refit_pixels >= 50"
            )
        if not (
            0.0 < self.smoothing <= 1.0
            and min(self.band_m, self.max_tilt_deg, self.max_offset_m, self.threshold_m) > 0
            and 0.0 <= self.min_depth_share < 1.0
        ):
            raise ValueError(
                "smoothing in (0, 1]; band_m, max_tilt_deg, max_offset_m and threshold_m > 0; min_depth_share in [0, 1)"
            )


def _lower_half_points(frame: Frame, count: int, rng: np.random.Generator) -> np.ndarray:
    """Camera-frame points of up to ``count`` random lower-half pixels with depth within :data:`GROUND_RANGE_M`
    (the ground dominates there for a camera pitched down; the region the full fit uses), at the frame's own
    resolution."""
    h, w = frame.depth.shape
    v = rng.integers(h // 2, h, count)
    u = rng.integers(0, w, count)
    z = frame.depth[v, u]
    keep = valid_depth(z, GROUND_RANGE_M)
    return pixels_to_points(u[keep], v[keep], z[keep], frame.intrinsics)


def _tilt(a: np.ndarray, b: np.ndarray) -> float:
    return math.acos(float(np.clip(a @ b, -1.0, 1.0)))


class MountTracker:
    """The mounting of one camera, followed from its frames (see the module doc).

    ``mounting(frame)`` returns the source's own mounting when the frame carries one; else the estimate
    when it fits the frame's ground (the check: a plane through a few hundred of the frame's points near
    the estimate must lie within ``max_tilt_deg`` and ``max_offset_m`` of it; that plane is noisy, so an
    estimate off by 1 degree of roll or 1 cm of height still passes some checks, one off by 2 cm or 0.8
    degrees of pitch almost none), and when it does not, the frame's own ground, fitted there and then
    (``agree_frames`` such frames in a row whose grounds agree replace the estimate). When a frame with
    depth shows too little ground for its own fit (a wall close ahead) the estimate is kept: a camera fixed
    to a chair does not move, and the safety check still tests what the frame shows. It raises
    :class:`GeometryError` before a first fit succeeds and for a frame with almost no depth in its lower
    half (``min_depth_share``: a blinded or disconnected depth stream has no mounting to plan with). With
    ``background`` (serve's and bench's way) the refits that refine the estimate run on a worker thread and
    their result is taken on a later frame. One planning loop calls ``mounting``: it is not shared between
    threads (the worker only fits points handed to it). ``close()`` stops the worker.
    """

    def __init__(self, config: TrackerConfig = TrackerConfig(), seed: int = 0, background: bool = True) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._plane: GroundPlane | None = None
        self._since_fit = 0
        self._misfits: list[GroundPlane] = []  # own grounds of the frames in a row the estimate did not fit
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mount") if background else None
        self._pending: Future | None = None
        self.frames = 0  # frames without their own mounting
        self.misfits = 0  # frames planned with their own ground because the estimate did not fit them
        self.kept = 0  # of those, frames with too little ground of their own: planned with the estimate
        self.refits = 0  # refining refits started
        self.replaced = 0  # times the estimate was replaced (the ground changed)
        self.refined = 0  # refining refits blended into the estimate
        self.blind = 0  # frames refused for too little depth

    @property
    def extrinsics(self) -> Extrinsics | None:
        """The current estimate (None before the first fit)."""
        return None if self._plane is None else self._plane.to_extrinsics()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def stats(self) -> dict:
        """The estimate (height m, pitch and roll degrees; None before the first fit) and the counters, for a
        status message (a snapshot: take it on the planning thread)."""
        return {
            "estimate": mount_values(self.extrinsics),
            "frames": self.frames,
            "misfits": self.misfits,
            "kept": self.kept,
            "no_depth": self.blind,
            "replaced": self.replaced,
            "refined": self.refined,
        }

    def mounting(self, frame: Frame) -> Extrinsics:
        if frame.extrinsics is not None:
            return frame.extrinsics
        self.frames += 1
        if self._plane is None:
            # the full fit, once, as every frame without a mounting used to get (GeometryError until one
            # frame shows ground)
            first = frame_mounting(processing_frame(frame))
            self._plane = GroundPlane(ground_normal_from_extrinsics(first), first.height, 1.0, 0.0, 0)
            return cast(Extrinsics, self.extrinsics)  # the plane was just set
        if self._pending is not None and self._pending.done():
            self._refine(self._pending.result())
            self._pending = None
        if not self._fits(frame):
            return self._own_ground(frame)
        self._misfits.clear()
        self._since_fit += 1
        if self._since_fit >= self.config.refit_every and self._pending is None:
            self.refits += 1
            self._since_fit = 0
            job = (
                _lower_half_points(frame, self.config.refit_pixels, self._rng),
                self._plane.normal.copy(),
                math.radians(20.0),
                self.refits,
            )
            if self._pool is None:
                self._refine(self._fit(*job))
            else:
                self._pending = self._pool.submit(self._fit, *job)
        return cast(Extrinsics, self.extrinsics)  # the plane is set (above)

    def _fits(self, frame: Frame) -> bool:
        """Whether the estimate fits this frame's ground (the per-frame check; a few hundred points). A
        :class:`GeometryError` for a frame with almost no depth in its lower half."""
        cfg, plane = self.config, self._plane
        assert plane is not None  # only mounting() calls this, once the plane is set
        points = _lower_half_points(frame, cfg.check_pixels, self._rng)
        if len(points) < cfg.min_depth_share * cfg.check_pixels:
            self.blind += 1
            self._misfits.clear()
            raise GeometryError(
                f"frame {frame.seq}: {100 * len(points) / cfg.check_pixels:.0f} % of the lower half "
                f"has depth (fewer than {100 * cfg.min_depth_share:.0f} %): the camera sees no ground"
            )
        band = points[np.abs(plane.signed_height(points)) < cfg.band_m]
        if len(band) < cfg.min_band_points:
            return False
        centroid = band.mean(axis=0)
        normal = np.linalg.svd(band - centroid, full_matrices=False)[2][-1]
        normal = normal if normal @ plane.normal >= 0 else -normal
        return self._close(GroundPlane(normal, -float(normal @ centroid), 0.0, 0.0, len(band)), plane)

    def _close(self, a: GroundPlane, b: GroundPlane) -> bool:
        cfg = self.config
        return (
            _tilt(a.normal, b.normal) <= math.radians(cfg.max_tilt_deg) and abs(a.height - b.height) <= cfg.max_offset_m
        )

    def _own_ground(self, frame: Frame) -> Extrinsics:
        """The mounting of a frame that the estimate does not fit: its own ground, else the estimate."""
        self.misfits += 1
        up = np.array([0.0, -1.0, 0.0])  # what the full fit expects: not the estimate, which does not fit
        plane = self._fit(
            _lower_half_points(frame, self.config.refit_pixels, self._rng), up, math.radians(45.0), self.misfits
        )
        if isinstance(plane, GeometryError):
            self.kept += 1
            self._misfits.clear()
            if self.kept == 1 or self.kept % 100 == 0:
                log.warning(
                    "frame %d: too little ground to fit (%s); planned with the tracked mounting "
                    "(%d such frames so far)",
                    frame.seq,
                    plane,
                    self.kept,
                )
            return cast(Extrinsics, self.extrinsics)  # only mounting() calls this, once the plane is set
        if self._misfits and not self._close(plane, self._misfits[-1]):
            self._misfits.clear()  # the grounds of these frames disagree: none replaces the estimate yet
        self._misfits.append(plane)
        if len(self._misfits) >= self.config.agree_frames:
            self._plane, self._since_fit = plane, 0
            self._misfits.clear()
            self.replaced += 1
            log.info("camera mounting changed: now %s", format_mount(cast(Extrinsics, self.extrinsics)))
        return plane.to_extrinsics()

    def _fit(self, points: np.ndarray, up: np.ndarray, max_tilt: float, seed: int) -> GroundPlane | GeometryError:
        try:
            return fit_ground_plane(
                points, threshold=self.config.threshold_m, iterations=100, seed=seed, expected_up=up, max_tilt=max_tilt
            )
        except GeometryError as err:
            return err

    def _refine(self, plane: GroundPlane | GeometryError) -> None:
        """A refining refit's result, blended into the estimate when it agrees with it (a frame it does not fit
        is the per-frame check's to find)."""
        assert self._plane is not None  # only mounting() calls this, once the plane is set
        if isinstance(plane, GeometryError) or not self._close(plane, self._plane):
            return
        a = self.config.smoothing
        normal = (1.0 - a) * self._plane.normal + a * plane.normal
        normal /= np.linalg.norm(normal)
        height = (1.0 - a) * self._plane.height + a * plane.height
        self._plane = GroundPlane(normal, height, plane.inlier_fraction, plane.rms_residual, plane.num_inliers)
        self.refined += 1


#: A spread above these says the frames do not share one mounting (a fixed camera's fits agree to a few mm and
#: a few tenths of a degree): ``calibrate --write`` then writes nothing.
SPREAD_M = 0.02
SPREAD_DEG = 1.0


@dataclass(frozen=True)
class Calibration:
    """The mounting from many frames: medians, their spread (standard deviations) and how many frames fitted."""

    extrinsics: Extrinsics
    height_sd_m: float
    pitch_sd: float
    roll_sd: float
    frames: int
    failed: int

    def consistent(self) -> bool:
        """Whether the frames shared one mounting: spreads within :data:`SPREAD_M` and :data:`SPREAD_DEG`."""
        return self.height_sd_m <= SPREAD_M and max(self.pitch_sd, self.roll_sd) <= math.radians(SPREAD_DEG)

    def mount_text(self) -> str:
        """``HEIGHT,PITCH,ROLL`` in metres and degrees, as ``--mount`` and serve's TOML take it."""
        e = self.extrinsics
        return f"{e.height:.3f},{math.degrees(e.pitch):.2f},{math.degrees(e.roll):.2f}"


def calibrate(frames, max_frames: int | None = None, progress=None) -> Calibration:
    """The camera's mounting over ``frames`` (an iterable of :class:`Frame`): the ground fitted to each, the
    median of each of height, pitch and roll. Frames without enough ground are counted in ``failed``; a
    :class:`GeometryError` when none fits."""
    fits, failed = [], 0
    for i, frame in enumerate(frames):
        if max_frames is not None and i >= max_frames:
            break
        try:
            e = frame_mounting(processing_frame(frame))  # the source's own, else the frame's ground
        except GeometryError as err:
            failed += 1
            log.info("frame %d: no ground to fit (%s)", frame.seq, err)
        else:
            fits.append((e.height, e.pitch, e.roll))
        if progress is not None:
            progress.update()
    if not fits:
        raise GeometryError(
            f"no frame showed enough ground to fit ({failed} tried); point the camera at the "
            "floor in front of the chair"
        )
    values = np.array(fits)
    med = np.median(values, axis=0)
    sd = values.std(axis=0)
    return Calibration(
        Extrinsics(height=float(med[0]), pitch=float(med[1]), roll=float(med[2])),
        float(sd[0]),
        float(sd[1]),
        float(sd[2]),
        len(fits),
        failed,
    )


def mount_values(e: Extrinsics | None) -> list[float] | None:
    """``[height m, pitch deg, roll deg]`` as status messages carry a mounting (None for none)."""
    if e is None:
        return None
    return [round(e.height, 4), round(math.degrees(e.pitch), 2), round(math.degrees(e.roll), 2)]


def parse_mount(text: str) -> Extrinsics:
    """``HEIGHT,PITCH[,ROLL]`` (metres, degrees: serve's ``--mount``, the form ``calibrate --write`` writes) ->
    the camera's Extrinsics, or a ValueError."""
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values) or not 0.05 <= values[0] <= 3.0:
        raise ValueError(f"--mount takes HEIGHT,PITCH[,ROLL]: metres (0.05..3) and degrees, e.g. 0.5,10; got '{text}'")
    roll = values[2] if len(values) == 3 else 0.0
    return Extrinsics(height=values[0], pitch=math.radians(values[1]), roll=math.radians(roll))


def format_mount(e: Extrinsics) -> str:
    return f"height {e.height:.3f} m, pitch {math.degrees(e.pitch):.2f} deg, roll {math.degrees(e.roll):.2f} deg"


def write_mount(path, mount_text: str) -> str:
    """Put ``mount = "..."`` into the TOML file ``path``: replace its ``mount`` line (the one set, else the first
    commented out), else add one before the first table; a file that does not exist is made. The result must
    still parse as TOML (when a TOML reader is installed) and is written whole or not at all. Returns what was
    done, for the user; a :class:`UsageError` when the file cannot be read, parsed or written."""
    import os
    from pathlib import Path

    path = Path(path)
    line = f'mount = "{mount_text}"'
    try:
        lines = path.read_text().splitlines() if path.exists() else None
    except (OSError, UnicodeDecodeError) as err:
        raise UsageError(f"cannot read {path}: {err}") from None
    if lines is None:
        text, done = f"# s2p2-edge serve options (see deploy/config/serve.toml)\n{line}\n", f"wrote {path}"
    else:
        # serve's keys are top-level: only the lines before the first [table] are its own
        top = next((i for i, t in enumerate(lines) if t.strip().startswith("[")), len(lines))
        keyed = [
            i for i, t in enumerate(lines[:top]) if "=" in t and t.lstrip("# ").split("=", 1)[0].strip() == "mount"
        ]
        active = [i for i in keyed if not lines[i].lstrip().startswith("#")]
        if active or keyed:
            i = (active or keyed)[0]
            lines[i] = line
            done = f"set mount in {path} (line {i + 1})"
        else:
            lines[top:top] = [line]
            done = f"added mount to {path}"
        text = "\n".join(lines) + "\n"
    try:
        import tomllib
    except ImportError:  # Python 3.10
        try:
            import tomli as tomllib
        except ImportError:  # no reader: serve's own checks the file when it starts
            tomllib = None
    if tomllib is not None:
        try:
            tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise UsageError(
                f"{path} would not be valid TOML with the new mount line ({err}); left as it was"
            ) from None
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise UsageError(f"cannot write {path}: {err.strerror or err}") from None
    return done
