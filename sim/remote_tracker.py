"""A simulated 2-D remote eye tracker on the workspace plane (the Tobii EyeX of paper 001).

The simulated participant of ``sim.participant`` (same anatomy, same oculomotor model:
fixations with drift and microsaccades, saccades, pursuit, vergence, blinks, head drift)
looks at points in the world; this tracker intersects each eye's visual axis with the
workspace plane, averages the two points (a binocular "gaze point" as Tobii reports
it; one eye when the other is closed), and adds what the tracker does to it:

- a per-participant *accuracy* offset: a fixed angular error of about ``accuracy_deg``
  in a random direction, what a remote tracker's calibration leaves (drawn from the seed);
- *precision* noise: white Gaussian angular noise whose sample-to-sample RMS is
  ``precision_rms_deg`` (Tobii's definition of precision);
- *data loss*: single lost frames and short bursts (a Markov chain, stationary fraction
  ``data_loss_fraction``), the blinks of the participant (both lids closed), and the
  participant's eyes leaving the operating distance of the tracker;
- *timing*: frames at ``nominal_rate_hz`` with jittered intervals, each stamped on
  arrival, ``latency_s`` after its capture.

Angles are applied about the cyclopean eye (the midpoint of the open eyes' rotation
centres), then the ray is intersected with the plane again and expressed in the plane's
pixel frame Sigma_WS (origin at the upper left corner, x right, y down; continuous,
(width_px, height_px) is the lower right corner). Gaze off the plane is reported as it
is (positions outside the pixel matrix); a ray that misses the plane is lost.

Every parameter, its unit and its source are in ``sim/REMOTE_TRACKER.md`` and next to
each field below. ``SimRemoteTracker`` implements ``backend.devices.PlaneGazeSource``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from backend.clock import SimClock
from backend.types import BinocularSample, DeviceHealth, DeviceStatus, PlaneGazeSample, Vec3
from sim.oculomotor import RandomStream
from sim.participant import ParticipantParams, SimParticipant

logger = logging.getLogger(__name__)

_DEG = math.pi / 180.0

GazeScript = Callable[[float], Vec3 | None]
"""What the participant looks at, as a function of time [s] -> world point [cm] (None: keep the last)."""


@dataclass(frozen=True, slots=True)
class PlaneGeometry:
    """The tracked workspace plane in the world frame (robot base, cm).

    ``corner_cm`` is the upper left corner as the participant sees it (the origin of
    Sigma_WS), ``right`` and ``down`` the unit directions of the pixel x and y axes,
    ``size_cm`` and ``size_px`` the rectangle's (width, height). ``tracker_cm`` is where
    the eye tracker sits (paper 001: "positioned at the bottom of the workspace"); None
    puts it at the middle of the bottom edge.
    """

    corner_cm: Vec3
    right: Vec3
    down: Vec3
    size_cm: tuple[float, float]
    size_px: tuple[int, int]
    tracker_cm: Vec3 | None = None

    def __post_init__(self) -> None:
        r, d = self.right, self.down
        if abs(math.hypot(*r) - 1.0) > 1e-6 or abs(math.hypot(*d) - 1.0) > 1e-6:
            raise ValueError("PlaneGeometry.right and .down must be unit vectors")
        if abs(r[0] * d[0] + r[1] * d[1] + r[2] * d[2]) > 1e-6:
            raise ValueError("PlaneGeometry.right and .down must be perpendicular")
        if not (self.size_cm[0] > 0 and self.size_cm[1] > 0):
            raise ValueError(f"PlaneGeometry.size_cm must be positive, got {self.size_cm}")
        if not (self.size_px[0] > 0 and self.size_px[1] > 0):
            raise ValueError(f"PlaneGeometry.size_px must be positive, got {self.size_px}")

    @staticmethod
    def default() -> PlaneGeometry:
        """A 40 x 30 cm upright board facing the participant, the front face of the default
        work volume (x -20..20, z 1..31 cm at y = 30 cm, 45 cm in front of the eyes), as a
        1280 x 960 px matrix (32 px/cm). The participant faces -y, so their right is -x."""
        return PlaneGeometry(
            Vec3(20.0, 30.0, 31.0), Vec3(-1.0, 0.0, 0.0), Vec3(0.0, 0.0, -1.0), (40.0, 30.0), (1280, 960)
        )

    @property
    def normal(self) -> Vec3:
        """right x down: into the plane, away from the participant."""
        r, d = self.right, self.down
        return Vec3(r[1] * d[2] - r[2] * d[1], r[2] * d[0] - r[0] * d[2], r[0] * d[1] - r[1] * d[0])

    @property
    def cm_per_px(self) -> tuple[float, float]:
        return self.size_cm[0] / self.size_px[0], self.size_cm[1] / self.size_px[1]

    @property
    def centre_cm(self) -> Vec3:
        return self.px_to_world(self.size_px[0] / 2.0, self.size_px[1] / 2.0)

    @property
    def tracker_position_cm(self) -> Vec3:
        if self.tracker_cm is not None:
            return self.tracker_cm
        return self.px_to_world(self.size_px[0] / 2.0, float(self.size_px[1]))

    def px_to_world(self, x_px: float, y_px: float) -> Vec3:
        sx, sy = self.cm_per_px
        a, b = x_px * sx, y_px * sy
        c, r, d = self.corner_cm, self.right, self.down
        return Vec3(c[0] + a * r[0] + b * d[0], c[1] + a * r[1] + b * d[1], c[2] + a * r[2] + b * d[2])

    def world_to_px(self, p: tuple[float, float, float]) -> tuple[float, float]:
        c, r, d = self.corner_cm, self.right, self.down
        q = (p[0] - c[0], p[1] - c[1], p[2] - c[2])
        sx, sy = self.cm_per_px
        return (q[0] * r[0] + q[1] * r[1] + q[2] * r[2]) / sx, (q[0] * d[0] + q[1] * d[1] + q[2] * d[2]) / sy

    def intersect(
        self, origin: tuple[float, float, float], direction: tuple[float, float, float]
    ) -> tuple[float, float, float] | None:
        """Where the ray from ``origin`` along ``direction`` meets the plane (None: it misses)."""
        n = self.normal
        denom = direction[0] * n[0] + direction[1] * n[1] + direction[2] * n[2]
        if abs(denom) < 1e-9:
            return None
        c = self.corner_cm
        s = ((c[0] - origin[0]) * n[0] + (c[1] - origin[1]) * n[1] + (c[2] - origin[2]) * n[2]) / denom
        if s <= 0:
            return None
        return origin[0] + s * direction[0], origin[1] + s * direction[1], origin[2] + s * direction[2]


@dataclass(frozen=True, slots=True)
class RemoteTrackerParams:
    """The tracker's data quality and timing (units in the names; sources in REMOTE_TRACKER.md)."""

    # Gibaldi et al. 2017 (Behav Res 49:923) measured ~55 Hz effective for the EyeX; Tobii
    # quotes 60 Hz (the Tobii 4C 90 Hz).
    nominal_rate_hz: float = 55.0
    # Inter-frame interval jitter, sd (assumption: a few ms on a USB consumer tracker).
    interval_jitter_sd_s: float = 0.002
    # Capture-to-arrival latency (Gibaldi et al. 2017: < 50 ms); samples are stamped on arrival.
    latency_s: float = 0.035
    # Systematic angular error per participant after calibration: magnitude drawn from
    # N(accuracy_deg, accuracy_sd_deg) (>= 0), direction uniform. Gibaldi et al. 2017: < 0.6 deg.
    accuracy_deg: float = 0.5
    accuracy_sd_deg: float = 0.1
    # Sample-to-sample RMS of the angular noise (Tobii's precision). Gibaldi et al. 2017:
    # < 0.25 deg. White noise: per-axis sd = precision / 2.
    precision_rms_deg: float = 0.25
    # Lost frames outside blinks: stationary fraction, share of single-frame drops, the
    # longest burst (assumption, typical of consumer remote trackers; Holmqvist et al. 2011).
    data_loss_fraction: float = 0.02
    data_loss_single_frame_prob: float = 0.5
    data_loss_burst_max_frames: int = 8
    # Eye-to-tracker distance where the tracker works (Tobii EyeX specification: 45-100 cm).
    operating_distance_min_cm: float = 45.0
    operating_distance_max_cm: float = 100.0
    # The participant model is stepped at least this often between frames (modelling choice:
    # saccades last 20-60 ms and deserve more than one step).
    internal_step_hz: float = 240.0

    def __post_init__(self) -> None:
        if not 10.0 <= self.nominal_rate_hz <= 1000.0:
            raise ValueError(f"nominal_rate_hz must be in [10, 1000], got {self.nominal_rate_hz}")
        for name in (
            "interval_jitter_sd_s",
            "latency_s",
            "accuracy_deg",
            "accuracy_sd_deg",
            "precision_rms_deg",
            "data_loss_fraction",
            "data_loss_single_frame_prob",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"RemoteTrackerParams.{name} must be >= 0, got {v}")
        if self.interval_jitter_sd_s > 0.2 / self.nominal_rate_hz:
            raise ValueError("interval_jitter_sd_s must stay below a fifth of the frame period")
        if self.data_loss_fraction >= 0.5 or self.data_loss_single_frame_prob > 1:
            raise ValueError("data_loss_fraction must be < 0.5 and data_loss_single_frame_prob <= 1")
        if self.data_loss_burst_max_frames < 2:
            raise ValueError("data_loss_burst_max_frames must be >= 2")
        if not 0 <= self.operating_distance_min_cm < self.operating_distance_max_cm:
            raise ValueError("operating distance must satisfy 0 <= min < max")
        if self.internal_step_hz < self.nominal_rate_hz:
            raise ValueError("internal_step_hz must be at least nominal_rate_hz")

    @classmethod
    def ideal(cls) -> RemoteTrackerParams:
        """No offset, no noise, no loss, no jitter (the participant's own eye movements remain)."""
        return cls(
            interval_jitter_sd_s=0.0,
            accuracy_deg=0.0,
            accuracy_sd_deg=0.0,
            precision_rms_deg=0.0,
            data_loss_fraction=0.0,
        )


def _fick(d: tuple[float, float, float]) -> tuple[float, float]:
    """Fick angles [deg] of a direction (azimuth towards +x, elevation up, 0/0 along -y)."""
    return math.degrees(math.atan2(d[0], -d[1])), math.degrees(math.atan2(d[2], math.hypot(d[0], d[1])))


def _direction(az_deg: float, el_deg: float) -> tuple[float, float, float]:
    a, e = az_deg * _DEG, el_deg * _DEG
    ce = math.cos(e)
    return ce * math.sin(a), -ce * math.cos(a), math.sin(e)


def _tracker_participant(params: ParticipantParams, plane: PlaneGeometry) -> ParticipantParams:
    """The participant as this tracker sees them: the eye-camera artefacts of the GT3D
    model (frame drops, glint outliers) are switched off, since this tracker has its own;
    the virtual eye cameras are aimed at the plane so that a lost pupil means a closed lid."""
    noise = dataclasses.replace(params.noise, data_loss_fraction=0.0, outlier_prob_per_frame=0.0)
    return dataclasses.replace(
        params, noise=noise, camera_aim_cm=plane.centre_cm, rest_target_cm=plane.centre_cm
    )


class SimRemoteTracker:
    """The simulated EyeX: a ``PlaneGazeSource`` driven by a ``SimParticipant``.

    ``advance_to(t)`` lets simulated time pass (it advances the clock when the tracker owns
    it); ``poll`` returns the samples that arrived up to the clock's time. With a shared
    clock that someone else advances, ``poll`` catches up by itself. What the participant
    looks at: ``look_at_px`` (a point on the plane), ``look_at_cm`` (a world point) or a
    ``script`` (time -> world point). ``participant`` is exposed for ``schedule_blink``
    and ``schedule_wink``.
    """

    kind = "plane gaze (simulated Tobii EyeX)"

    def __init__(
        self,
        participant_params: ParticipantParams | None = None,
        seed: int = 0,
        *,
        plane: PlaneGeometry | None = None,
        params: RemoteTrackerParams | None = None,
        clock: SimClock | None = None,
        name: str = "sim-eyex",
    ) -> None:
        self.name = name
        self.plane = plane or PlaneGeometry.default()
        self.params = params or RemoteTrackerParams()
        self.nominal_rate_hz: float = self.params.nominal_rate_hz
        self.plane_size_px: tuple[int, int] = self.plane.size_px
        pp = participant_params if participant_params is not None else ParticipantParams.sample(seed)
        self.participant = SimParticipant(_tracker_participant(pp, self.plane), seed)
        self._owns_clock = clock is None
        self.clock = clock or SimClock()
        self.lock = threading.RLock()
        s_offset, s_noise, s_loss = np.random.SeedSequence([seed, 0xE7E5]).spawn(3)
        p = self.params
        g = np.random.default_rng(s_offset)
        magnitude = max(0.0, p.accuracy_deg + p.accuracy_sd_deg * float(g.normal()))
        angle = float(g.uniform(0.0, 2.0 * math.pi))
        # The participant's systematic error: (horizontal, vertical) visual angle [deg].
        self.offset_deg: tuple[float, float] = (magnitude * math.cos(angle), magnitude * math.sin(angle))
        self._noise = RandomStream(np.random.default_rng(s_noise))
        self._loss = RandomStream(np.random.default_rng(s_loss))
        mean_len = (
            p.data_loss_single_frame_prob
            + (1.0 - p.data_loss_single_frame_prob) * (2 + p.data_loss_burst_max_frames) / 2.0
        )
        f = p.data_loss_fraction
        self._p_loss_start = f / (mean_len * (1.0 - f)) if f > 0 else 0.0
        self._loss_frames_left = 0
        self._period_s = 1.0 / p.nominal_rate_hz
        self._next_capture_s = self.clock.now()
        self._last_step_s: float | None = None
        self._target: Vec3 = self.plane.centre_cm
        self._script: GazeScript | None = None
        self._out: deque[PlaneGazeSample] = deque(maxlen=100_000)
        self._open = False
        self._in_range = True
        self._frames = 0
        self._valid_frames = 0
        logger.debug("remote tracker ready: offset %.2f deg, seed %d", magnitude, seed)

    # -- what the participant looks at -------------------------------------------------------
    def look_at_px(self, x_px: float, y_px: float) -> None:
        """Look at a point on the plane, in its pixel frame."""
        self.look_at_cm(self.plane.px_to_world(x_px, y_px))

    def look_at_cm(self, target_world_cm: Vec3) -> None:
        with self.lock:
            self._script = None
            self._target = Vec3(*target_world_cm)

    def follow(self, script: GazeScript | None) -> None:
        """Look where ``script(t_s)`` says at every step (None: stop following, keep the last target)."""
        with self.lock:
            self._script = script

    # -- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        with self.lock:
            self._open = True

    def close(self) -> None:
        with self.lock:
            self._open = False

    def status(self) -> DeviceStatus:
        with self.lock:
            if not self._open:
                health = DeviceHealth.DISCONNECTED
                detail = "closed"
            elif not self._in_range:
                health = DeviceHealth.DEGRADED
                detail = (
                    "participant outside the tracker's operating distance "
                    f"({self.params.operating_distance_min_cm:.0f}-{self.params.operating_distance_max_cm:.0f} cm)"
                )
            else:
                health = DeviceHealth.OK
                detail = (
                    f"{self.nominal_rate_hz:.0f} Hz, accuracy {self.params.accuracy_deg:.2f} deg, "
                    f"precision {self.params.precision_rms_deg:.2f} deg RMS"
                )
            valid = self._valid_frames / self._frames if self._frames else 0.0
            return DeviceStatus(
                self.name,
                self.kind,
                health,
                self.nominal_rate_hz,
                detail,
                {"valid_fraction": valid, "offset_deg": math.hypot(*self.offset_deg)},
            )

    # -- time ----------------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Let simulated time pass up to ``t_s`` (advancing the clock when this tracker owns it)."""
        with self.lock:
            if self._owns_clock and t_s > self.clock.now():
                self.clock.advance_to(t_s)
            self._catch_up(min(t_s, self.clock.now()))

    def poll(self) -> list[PlaneGazeSample]:
        with self.lock:
            self._catch_up(self.clock.now())
            out = list(self._out)
            self._out.clear()
            return out if self._open else []

    def _catch_up(self, now_s: float) -> None:
        p = self.params
        while self._next_capture_s + p.latency_s <= now_s + 1e-12:
            capture = self._next_capture_s
            self._out.append(self._frame(capture))
            interval = self._period_s
            if p.interval_jitter_sd_s > 0:
                interval += p.interval_jitter_sd_s * self._loss.normal()
                interval = min(max(interval, 0.5 * self._period_s), 1.5 * self._period_s)
            self._next_capture_s = capture + interval

    # -- one frame ------------------------------------------------------------------------------
    def _step_participant(self, t_s: float) -> BinocularSample:
        sp = self.participant
        last = self._last_step_s
        n = 1 if last is None else max(1, math.ceil((t_s - last) * self.params.internal_step_hz - 1e-9))
        sample = None
        for k in range(1, n + 1):
            tk = t_s if (k == n or last is None) else last + (t_s - last) * k / n
            target = self._script(tk) if self._script is not None else self._target
            if target is not None:
                self._target = Vec3(*target)
            sample = sp.step(tk, self._target)
        self._last_step_s = t_s
        assert sample is not None
        return sample

    def _frame(self, capture_s: float) -> PlaneGazeSample:
        p = self.params
        stamp = capture_s + p.latency_s
        obs = self._step_participant(capture_s)
        self._frames += 1
        lost = PlaneGazeSample(stamp, math.nan, math.nan, False)
        # Frame drops run on their own clock of frames, whatever the eyes do.
        if self._loss_frames_left > 0:
            self._loss_frames_left -= 1
            return lost
        if self._p_loss_start > 0 and self._loss.uniform() < self._p_loss_start:
            if self._loss.uniform() < p.data_loss_single_frame_prob:
                n = 1
            else:
                n = 2 + int(self._loss.uniform() * (p.data_loss_burst_max_frames - 1))
            self._loss_frames_left = n - 1
            return lost
        sp = self.participant
        centres = sp.eye_centres_world_cm
        # The tracker must find the eyes first: the cyclopean eye within its operating distance.
        head = tuple(0.5 * (centres[0][j] + centres[1][j]) for j in range(3))
        distance = math.dist(head, self.plane.tracker_position_cm)
        self._in_range = p.operating_distance_min_cm <= distance <= p.operating_distance_max_cm
        if not self._in_range:
            return lost
        axes = sp.visual_axes_world()
        hits = []
        origins = []
        for i, pupil in enumerate((obs.left, obs.right)):
            if not pupil.valid:
                continue  # this lid is closed
            hit = self.plane.intersect(centres[i], axes[i])
            if hit is not None:
                hits.append(hit)
                origins.append(centres[i])
        if not hits:
            return lost  # both lids closed (blink) or looking away from the plane
        k = 1.0 / len(hits)
        por = (k * sum(h[0] for h in hits), k * sum(h[1] for h in hits), k * sum(h[2] for h in hits))
        eye = (k * sum(o[0] for o in origins), k * sum(o[1] for o in origins), k * sum(o[2] for o in origins))
        az, el = _fick((por[0] - eye[0], por[1] - eye[1], por[2] - eye[2]))
        h_deg, v_deg = self.offset_deg
        sd = 0.5 * p.precision_rms_deg
        if sd > 0:
            h_deg += sd * self._noise.normal()
            v_deg += sd * self._noise.normal()
        el_m = el + v_deg
        az_m = az + h_deg / max(math.cos(el_m * _DEG), 0.1)
        measured = self.plane.intersect(eye, _direction(az_m, el_m))
        if measured is None:
            return lost
        x_px, y_px = self.plane.world_to_px(measured)
        self._valid_frames += 1
        return PlaneGazeSample(stamp, x_px, y_px, True)
