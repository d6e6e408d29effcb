"""The bionic eye's closed loop (paper 002, Fig. 4): frame -> target -> image error -> visual
servo + VOR feed-forward from the IMU -> eye command.

The loop owns no time and no thread: ``EyeLoop.tick()`` polls the three devices once (the eye's
state, IMU samples, new frames), feeds the controller, and sends one command. A runner calls it at
the IMU's rate, in simulated time (``backend.runtime.eye_cli.run_sim_eye``) or from a fixed-rate
worker against real devices; tests drive it directly.

Per frame:

1. the target locator gives the target's centroid s in pixels (``ParticleFilterLocator``: the
   SKL spatiogram particle filter of ``backend.tracking.particle_filter``; ``TruthLocator``:
   the target's true projection at the frame's exposure, a perfect tracker for the simulator);
2. the image error of eq. (11), e = s - s* with s* the principal point;
3. the controller (``ServoVorController``: ``backend.tracking.servo.VisualServo``, eqs. 12-14)
   turns it into the eye's set-point, given the eye's orientation *at the frame's exposure*
   (from the eye's state history: a frame arrives a latency after it was exposed).

Per IMU sample, with VOR on, the controller steps ``backend.tracking.vor.VorFilter`` (eq. 15's
head path) and adds its counter-rotation to the set-point; with VOR off it never sees the IMU.
Every tick sends the sum; the device clamps it to the SPM's workspace and speed limit.

``FrameRecord`` keeps, per frame, what the loop measured (the error in pixels, NaN when the
locator had no target), for scoring and traces.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from backend.devices import EyeCamera, EyeDevice, ImuSource
from backend.tracking import spm
from backend.tracking.camera import PinholeCamera
from backend.tracking.servo import ServoGains, VisualServo
from backend.tracking.vor import VorFilter, VorParameters
from backend.types import EyeAngles, EyeCommand, Frame, ImuSample

if TYPE_CHECKING:
    from backend.tracking.particle_filter import TrackerConfig

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
Box = tuple[float, float, float, float]
# What ``ParticleFilterLocator`` changes in the tracker's defaults (see there).
TRACKER_OVERRIDES: dict[str, Any] = {"normalise_light": False, "codebook": 0}


# -- where the target is in a frame --------------------------------------------------------------
class TargetLocator(Protocol):
    """Finds the target in a frame: its centroid (u, v) in pixels, or None when it has none."""

    name: str

    def locate(self, frame: Frame) -> tuple[float, float] | None: ...


class TruthLocator:
    """The perfect tracker: the target's true projection at the frame's exposure, from a truth
    source (the simulator's ``EyeWorld.truth``), None when it is outside the image."""

    name = "truth"

    def __init__(self, truth_px: Callable[[int], tuple[float, float] | None]) -> None:
        self._truth_px = truth_px

    def locate(self, frame: Frame) -> tuple[float, float] | None:
        return self._truth_px(frame.frame_index)


class ParticleFilterLocator:
    """Paper 002's SKL spatiogram particle filter (``SpatiogramTracker``), initialised on the first
    frame from a box given by ``initial_box`` (the operator's or a detector's selection).

    Unless a config is given, two of the tracker's defaults are changed for a camera that turns
    with the eye (``TRACKER_OVERRIDES``), both measured in the simulator (seed 0, VOR on, 60 s):

    - ``normalise_light=False``: the normalisation rescales each frame's brightness to the first
      frame's to cope with illumination changes, but when the camera turns between sky and ground
      the mean brightness changes with the view, not the light, and the rescaled colours no longer
      match the template: the target was lost within three frames of the eye's first 0.1 rad turn.
      A camera with a fixed exposure under constant light needs no normalisation.
    - ``codebook=0`` (fixed HSV bins instead of a 32-colour codebook fitted to the first frame):
      with the fitted codebook the similarity decayed after ~20 s and the target was declared lost
      on 1099 of 1739 frames although it stayed in view; with fixed bins it was never lost
      (seeds 0-2)."""

    name = "pf"

    def __init__(
        self,
        initial_box: Callable[[Frame], Box | None],
        *,
        config: TrackerConfig | None = None,
        seed: int = 0,
    ) -> None:
        from backend.tracking.particle_filter import SpatiogramTracker, TrackerConfig

        self._initial_box = initial_box
        self._tracker = SpatiogramTracker(config or TrackerConfig(seed=seed, **TRACKER_OVERRIDES))
        self._started = False
        self.lost_frames = 0
        # The tracker's latest box (left, top, width, height) [px], for the console's camera view.
        self.last_box: Box | None = None

    def particles_px(self, at_most: int = 100) -> list[tuple[float, float]]:
        """Up to ``at_most`` of the filter's particles (box centres), for the console's camera view."""
        centres = self._tracker.particle_centres()
        if centres is None:
            return []
        xs, ys = centres
        step = max(1, len(xs) // at_most)
        return [(float(x), float(y)) for x, y in zip(xs[::step], ys[::step], strict=True)]

    def locate(self, frame: Frame) -> tuple[float, float] | None:
        image = np.asarray(frame.image)
        if not self._started:
            box = self._initial_box(frame)
            if box is None:
                return None
            self._tracker.init(image, box)
            self._started = True
            self.last_box = box
            left, top, w, h = box
            return left + (w - 1) / 2.0, top + (h - 1) / 2.0
        result = self._tracker.update(image)
        if result.lost:
            self.lost_frames += 1
            self.last_box = None
            return None
        self.last_box = result.box
        left, top, w, h = result.box
        return left + (w - 1) / 2.0, top + (h - 1) / 2.0


# -- the controller ---------------------------------------------------------------------------------
class EyeController(Protocol):
    """Turns target sightings and (with VOR) gyro samples into the eye's orientation set-point."""

    vor: bool

    def on_imu(self, sample: ImuSample, eye_now: EyeAngles) -> None: ...

    def on_frame(
        self, exposure_t_s: float, error_px: tuple[float, float] | None, eye_at_exposure: EyeAngles
    ) -> None: ...

    def command(self, t_s: float) -> EyeAngles: ...


class ServoVorController:
    """``VisualServo`` plus ``VorFilter``'s feed-forward, composed as the paper's Fig. 4 does.

    The VOR (eq. 15's head path, driven by the gyro at the IMU's rate) gives the compensation
    E_vor(t) that counter-rotates the eye against the base; the command is the visual servo's
    set-point plus E_vor(now). The servo runs in the frame the VOR stabilises: on each frame it is
    given the eye's orientation *at the frame's exposure* less the compensation of that moment,
    E_vor(t_e), so it sees the target's direction as if the base had not moved, and the base's
    motion is compensated once (by the VOR), not twice. The exposure time also keeps the servo
    from chasing its own latency (``VisualServo``: with consistent measurements the target's
    direction does not depend on where the eye points). With VOR off the servo alone follows the
    target in the base's frame, bumps included, one frame late.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        *,
        vor: bool,
        servo_gains: ServoGains | None = None,
        vor_params: VorParameters | None = None,
        spm_params: spm.SpmParameters = spm.DEFAULT_SPM,
    ) -> None:
        self.vor = vor
        self.servo = VisualServo(camera, servo_gains, spm_params)
        self.vor_filter = VorFilter(vor_params or VorParameters())
        self._zero = EyeAngles(0.0, 0.0, 0.0)
        self._comp = self._zero
        self._comp_hist: deque[tuple[float, EyeAngles]] = deque(maxlen=500)
        self._last_imu_t: float | None = None
        self._last_frame_t: float | None = None
        self._setpoint: EyeAngles | None = None

    def on_imu(self, sample: ImuSample, eye_now: EyeAngles) -> None:
        if not self.vor:
            return
        if self._last_imu_t is not None and sample.t_s > self._last_imu_t:
            self._comp = self.vor_filter.step(
                sample.gyro_rad_s, None, sample.t_s - self._last_imu_t, eye_angles=eye_now
            )
        self._last_imu_t = sample.t_s
        self._comp_hist.append((sample.t_s, self._comp))

    def _comp_at(self, t_s: float) -> EyeAngles:
        """The VOR's compensation at ``t_s`` (the last one computed at or before it)."""
        for t, comp in reversed(self._comp_hist):
            if t <= t_s + 1e-9:
                return comp
        return self._zero

    def on_frame(
        self, exposure_t_s: float, error_px: tuple[float, float] | None, eye_at_exposure: EyeAngles
    ) -> None:
        comp = self._comp_at(exposure_t_s) if self.vor else self._zero
        visual = EyeAngles(*(a - c for a, c in zip(eye_at_exposure, comp, strict=True)))
        dt = 1.0 / 30.0 if self._last_frame_t is None else exposure_t_s - self._last_frame_t
        if dt <= 0.0:
            return
        self._last_frame_t = exposure_t_s
        self._setpoint = self.servo.step(error_px, dt, visual)

    def command(self, t_s: float) -> EyeAngles:
        comp = self._comp if self.vor else self._zero
        base = self._setpoint if self._setpoint is not None else self._zero
        return EyeAngles(*(a + c for a, c in zip(base, comp, strict=True)))


# -- the loop ------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class FrameRecord:
    """One frame as the loop saw it: the measured image error e = s - s* [px] (NaN: no target)."""

    frame_index: int
    arrival_t_s: float
    exposure_t_s: float
    error_px: tuple[float, float]
    eye: EyeAngles
    command: EyeAngles


class EyeLoop:
    """One tick: IMU samples -> controller, new frames -> locator -> error -> controller, then one
    command to the eye (clamped by the device; ``last_sent`` is what it accepted)."""

    def __init__(
        self,
        eye: EyeDevice,
        camera: EyeCamera,
        imu: ImuSource,
        camera_model: PinholeCamera,
        locator: TargetLocator,
        controller: EyeController,
        *,
        frame_latency_s: float,
        max_speed_rad_s: float = 6.0,
        keep_records: int = 1_000_000,
    ) -> None:
        self.eye, self.camera, self.imu = eye, camera, imu
        self.camera_model = camera_model
        self.locator = locator
        self.controller = controller
        self.frame_latency_s = frame_latency_s
        self.max_speed_rad_s = max_speed_rad_s
        self.records: deque[FrameRecord] = deque(maxlen=keep_records)
        self._eye_hist: deque[tuple[float, EyeAngles]] = deque(maxlen=500)
        self.last_sent: EyeCommand | None = None

    def _eye_at(self, t_s: float) -> EyeAngles:
        """The eye's measured orientation at ``t_s`` (linear between the ticks' states)."""
        hist = self._eye_hist
        if not hist:
            return EyeAngles(0.0, 0.0, 0.0)
        later: tuple[float, EyeAngles] | None = None
        for t0, a0 in reversed(hist):
            if t0 <= t_s:
                if later is None or later[0] <= t0:
                    return a0
                t1, a1 = later
                f = (t_s - t0) / (t1 - t0)
                return EyeAngles(*(x0 + f * (x1 - x0) for x0, x1 in zip(a0, a1, strict=True)))
            later = (t0, a0)
        return hist[0][1]

    def tick(self) -> EyeCommand:
        state = self.eye.state()
        self._eye_hist.append((state.t_s, state.angles))
        for sample in self.imu.poll():
            self.controller.on_imu(sample, state.angles)
        u0, v0 = self.camera_model.principal_point_px
        for frame in self.camera.poll():
            exposure = frame.t_s - self.frame_latency_s
            eye_then = self._eye_at(exposure)
            px = self.locator.locate(frame)
            err = (
                (math.nan, math.nan) if px is None else (px[0] - u0, px[1] - v0)
            )  # eq. (11), s* = principal point
            self.controller.on_frame(exposure, None if px is None else err, eye_then)
            cmd_angles = self.last_sent.angles if self.last_sent is not None else state.angles
            self.records.append(
                FrameRecord(frame.frame_index, frame.t_s, exposure, err, eye_then, cmd_angles)
            )
        angles = self.controller.command(state.t_s)
        self.last_sent = self.eye.send(EyeCommand(state.t_s, angles, self.max_speed_rad_s))
        return self.last_sent
