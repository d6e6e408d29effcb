"""Live head-drift correction for a pupils-only calibration (issue 14 part 5).

Pupil-only tracking cannot tell a head translation from an eye rotation: 0.1 mm of head
drift moves both pupils by about 1 px and the gaze estimate by most of a centimetre
(``backend.calibration.model.Recentred``). While the gaze cursor is used the system knows
where the gripper is (``ArmState.ee_xyz_cm``, measured), so a moment when the participant is
known to look at the gripper measures the common pupil shift: ``estimate_pupil_offset``
(Gauss-Newton) finds it and ``Recentred`` takes it out of every later sample.

Two kinds of moment are used, and nothing else:

- **A confirmed grasp**: a wink closes the gripper while the arm stands where it arrived. The
  fixation just before the wink (``window_s``, ending ``lid_margin_s`` before the lid moved) is
  taken to be on the gripper: the participant confirms it is where they want it.
- **Smooth pursuit of the moving gripper**: over ``pursuit_window_s`` while the arm moves, the
  per-sample estimate follows the gripper's measured path (correlation of the two positions
  along the path, at the best pursuit lag, at least ``min_correlation``; the directions of travel
  agree). An eye that stays on the object it asked for does not follow the path and is not used.

Rules that refuse a moment (the correction is never learnt from an ambiguous one), each with
its reason:

1. ``too_few``: fewer than ``min_samples`` valid samples. A short window's median is noise.
2. ``blink``: a pupil was lost for longer than ``max_gap_s`` in the window. Around a blink the
   lids distort the pupil centres and the eye may move; what follows is another fixation. A
   single lost frame (the detector missing one image, ~1 % of frames) is only left out.
3. ``arm_moving`` (grasp): the arm moved during the fixation, or is still on its way. The
   participant may be looking ahead of it or at where it is going.
4. ``not_a_fixation`` (grasp): the pupils spread more than ``max_dispersion_px`` (5th to 95th
   percentile, so a glint taken for the pupil in one frame does not count): the eye moved.
5. ``uncertain``: the calibration's sd is above the safety gate (``max_sd_cm``). Outside what
   the calibration covers its errors are not a head shift, and a shift fitted there would
   distort everywhere else.
6. ``off_target``: the estimate (with the correction so far) is not within its uncertainty
   of the gripper (``same_target_radius`` combined sds; the gripper's own sd is
   ``target_sd_cm``, the size of the gripper and what it holds). The participant was looking
   at something else.
7. ``not_pursuit`` (pursuit): the gripper moved less than ``min_pursuit_path_cm`` or slower
   than ``min_pursuit_speed_cm_s``, or the estimate did not follow it (correlation, direction).
8. ``not_drift``: the fitted shift does not bring the estimate closer to the gripper by at
   least a third: the error is not a common pupil shift.

Each accepted moment moves the correction ``blend`` of the way to its estimate (an
exponential average: one moment never sets the correction alone), and the correction never
exceeds ``max_shift_px`` (0.3 mm of head drift is about 3 px; a chin rest keeps drift within
tenths of a millimetre, so 8 px, about 0.75 mm, is beyond any drift a correction should follow:
more than that is a moved participant, who should be recalibrated).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.model import GPCalibration, Recentred, estimate_pupil_offset
from backend.control.uncertainty import same_target_radius, within_uncertainty
from backend.errors import CalibrationError
from backend.types import BinocularSample, GazePoint, Vec3

DriftSource = Literal["grasp", "pursuit"]
_ZERO = Vec3(0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class DriftParams:
    """The rules' thresholds (see the module docstring for each rule's reason)."""

    max_shift_px: float = 8.0  # bound on the correction's length [px] (~0.75 mm of head drift)
    blend: float = 0.5  # fraction of the way to a moment's estimate per update (0..1]
    min_samples: int = 24  # valid samples a moment needs (0.2 s at 120 Hz)
    window_s: float = 0.6  # the fixation before a grasp's wink that is used [s]
    lid_margin_s: float = 0.1  # left out just before the wink: the lid is already moving [s]
    max_dispersion_px: float = 15.0  # pupil spread of a fixation (paper 000 sec. III) [px]
    still_tolerance_cm: float = 0.3  # the gripper moved less than this in a grasp's window [cm]
    target_sd_cm: float = 1.0  # per axis: where on the gripper or its load the eye rests [cm]
    confidence: float = 0.95  # share of the uncertainty ellipsoid that counts as on target
    max_sd_cm: float = 3.0  # the safety gate's sd limit [cm]
    pursuit_window_s: float = 1.0  # length of a pursuit window [s]
    min_pursuit_path_cm: float = 4.0  # the gripper's path in a pursuit window [cm]
    min_pursuit_speed_cm_s: float = 2.0  # its mean speed [cm/s]
    min_correlation: float = 0.9  # estimate vs gripper along the path
    max_lag_s: float = 0.2  # pursuit lag searched (the eye trails a moving target) [s]
    max_gap_s: float = 0.05  # a longer loss of a pupil is a blink (blinks last 0.1-0.4 s) [s]

    def __post_init__(self) -> None:
        if not 0.0 < self.blend <= 1.0:
            raise ValueError(f"blend must be in (0, 1], got {self.blend}")
        if not self.max_shift_px >= 0.0:
            raise ValueError(f"max_shift_px must be >= 0, got {self.max_shift_px}")
        if self.min_samples < 5:
            raise ValueError("min_samples must be at least 5 (the offset fit needs them)")


@dataclass(frozen=True, slots=True)
class TrackedSample:
    """One gaze sample with what the arm did then. ``gaze``: the cursor's estimate (with the
    correction of the time), None without both pupils."""

    t_s: float
    sample: BinocularSample
    gaze: GazePoint | None
    arm_xyz_cm: Vec3
    arm_moving: bool


@dataclass(frozen=True, slots=True)
class DriftUpdate:
    t_s: float
    source: DriftSource
    offset_px: tuple[float, float]  # the correction now
    step_px: tuple[float, float]  # how much this moment changed it
    error_before_cm: float  # the moment's median error against the gripper, before and after
    error_after_cm: float
    n_samples: int
    bounded: bool  # the bound clipped it


@dataclass(frozen=True, slots=True)
class DriftSkipped:
    t_s: float
    source: DriftSource
    code: str
    reason: str


@dataclass(frozen=True, slots=True)
class DriftState:
    """What the live page shows."""

    on: bool
    note: str  # why it is off, or what it learns from
    offset_px: tuple[float, float]
    correction_cm: float  # the correction's size at the last gaze point [cm]
    updated_t_s: float | None  # None: never
    updates: int


def _longest_gap_s(window: Sequence[TrackedSample]) -> float:
    """The longest stretch of ``window`` without both pupils [s] (first lost to next seen)."""
    longest, lost_since = 0.0, None
    for s in window:
        if not s.sample.both_valid:
            lost_since = s.t_s if lost_since is None else lost_since
        elif lost_since is not None:
            longest, lost_since = max(longest, s.t_s - lost_since), None
    if lost_since is not None:
        longest = max(longest, window[-1].t_s - lost_since + 1e-3)
    return longest


def _spread(xy: np.ndarray) -> float:
    lo, hi = np.percentile(xy, [5.0, 95.0], axis=0)
    return float(np.max(hi - lo))


def _valid(window: Sequence[TrackedSample]) -> list[TrackedSample]:
    return [s for s in window if s.sample.both_valid and s.gaze is not None]


def _pupils(window: Sequence[TrackedSample]) -> tuple[np.ndarray, np.ndarray]:
    left = np.array([[s.sample.left.x_px, s.sample.left.y_px] for s in window], dtype=np.float64)
    right = np.array([[s.sample.right.x_px, s.sample.right.y_px] for s in window], dtype=np.float64)
    return left, right


class DriftEstimator:
    """The cursor's mapper with a live drift correction: ``predict_one`` maps through
    ``Recentred(model, offset_px)``; ``from_grasp`` / ``from_pursuit`` update the offset."""

    def __init__(self, model: GPCalibration | PolynomialCalibration, params: DriftParams | None = None) -> None:
        self.model = model
        self.params = params or DriftParams()
        self.radius = same_target_radius(self.params.confidence)
        self._offset = np.zeros(2)
        self._mapper = Recentred(model, self._offset)
        self._last: BinocularSample | None = None
        self.updated_t_s: float | None = None
        self.updates = 0

    @property
    def offset_px(self) -> tuple[float, float]:
        return float(self._offset[0]), float(self._offset[1])

    # -- GazeMapper ---------------------------------------------------------------------
    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        if sample.both_valid:
            self._last = sample
        return self._mapper.predict_one(sample)

    # -- learning -----------------------------------------------------------------------
    def from_grasp(self, window: Sequence[TrackedSample], t_s: float) -> DriftUpdate | DriftSkipped:
        """A confirmed grasp: the fixation ``window`` (before the wink) was on the gripper."""
        p = self.params

        def skip(code: str, reason: str) -> DriftSkipped:
            return DriftSkipped(t_s, "grasp", code, reason)

        valid = self._enough_clean_samples(window, "the fixation", skip)
        if isinstance(valid, DriftSkipped):
            return valid
        if any(s.arm_moving for s in valid) or max(
            s.arm_xyz_cm.distance_to(valid[-1].arm_xyz_cm) for s in valid
        ) > p.still_tolerance_cm:
            return skip("arm_moving", "the arm moved during the fixation")
        left, right = _pupils(valid)
        spread = max(_spread(left), _spread(right))
        if spread > p.max_dispersion_px:
            return skip("not_a_fixation", f"the pupils moved {spread:.0f} px during it")
        target = np.array(valid[-1].arm_xyz_cm)
        return self._learn(valid, np.repeat(target[None, :], len(valid), axis=0), "grasp", t_s)

    def _enough_clean_samples(
        self, window: Sequence[TrackedSample], what: str, skip: Callable[[str, str], DriftSkipped]
    ) -> list[TrackedSample] | DriftSkipped:
        """Rules 1 and 2, shared by both kinds of moment: no blink in ``window``, enough valid samples."""
        if _longest_gap_s(window) > self.params.max_gap_s:
            return skip("blink", f"a pupil was lost during {what} (a blink)")
        valid = _valid(window)
        if len(valid) < self.params.min_samples:
            return skip("too_few", f"{len(valid)} samples of {what}, {self.params.min_samples} needed")
        return valid

    def from_pursuit(self, window: Sequence[TrackedSample], t_s: float) -> DriftUpdate | DriftSkipped:
        """A window while the arm moved: used only if the estimate followed the gripper."""
        p = self.params

        def skip(code: str, reason: str) -> DriftSkipped:
            return DriftSkipped(t_s, "pursuit", code, reason)

        valid = self._enough_clean_samples(window, "the pursuit", skip)
        if isinstance(valid, DriftSkipped):
            return valid
        if not all(s.arm_moving for s in valid):
            return skip("not_pursuit", "the arm stood still in part of the window")
        t = np.array([s.t_s for s in valid])
        arm = np.array([tuple(s.arm_xyz_cm) for s in valid])
        est = np.array([tuple(s.gaze.xyz_cm) for s in valid if s.gaze is not None])
        duration = float(t[-1] - t[0])
        path = float(np.linalg.norm(np.diff(arm, axis=0), axis=1).sum())
        if duration <= 0 or path < p.min_pursuit_path_cm or path / duration < p.min_pursuit_speed_cm_s:
            return skip("not_pursuit", f"the gripper moved {path:.1f} cm in {duration:.2f} s")
        lag_s, corr = _best_lag(t, arm, est, p.max_lag_s)
        if corr < p.min_correlation:
            return skip("not_pursuit", f"the estimate did not follow the gripper (correlation {corr:.2f})")
        targets = np.column_stack([np.interp(t - lag_s, t, arm[:, k]) for k in range(3)])
        keep = t - lag_s >= t[0]  # no target before the window began
        kept = [s for s, k in zip(valid, keep, strict=True) if k]
        if len(kept) < p.min_samples:
            return skip("too_few", f"{len(kept)} samples after the pursuit lag, {p.min_samples} needed")
        return self._learn(kept, targets[keep], "pursuit", t_s)

    def _learn(
        self, valid: list[TrackedSample], targets: np.ndarray, source: DriftSource, t_s: float
    ) -> DriftUpdate | DriftSkipped:
        p = self.params

        def skip(code: str, reason: str) -> DriftSkipped:
            return DriftSkipped(t_s, source, code, reason)

        points = [s.gaze for s in valid if s.gaze is not None]
        sd = np.median(np.array([tuple(g.sd_cm) for g in points]), axis=0)
        if not float(np.sqrt(np.sum(sd * sd))) <= p.max_sd_cm:
            return skip("uncertain", f"the calibration's sd was {float(np.sqrt(np.sum(sd * sd))):.1f} cm, above the gate")
        est = np.array([tuple(g.xyz_cm) for g in points])
        err = est - targets
        centre_est = Vec3(*np.median(est, axis=0))
        centre_target = Vec3(*np.median(targets, axis=0))
        # The fixation's sd: the calibration's and the scatter of its samples (as the cursor's).
        fix_sd = Vec3(*np.sqrt(sd * sd + np.var(err, axis=0, ddof=1)))
        t_sd = Vec3(p.target_sd_cm, p.target_sd_cm, p.target_sd_cm)
        before = float(np.linalg.norm(np.median(err, axis=0)))
        if not within_uncertainty(centre_est, fix_sd, centre_target, t_sd, self.radius):
            return skip("off_target", f"the gaze was {before:.1f} cm from the gripper, outside its uncertainty")
        left, right = _pupils(valid)
        try:
            full = estimate_pupil_offset(self.model, left, right, targets)
        except CalibrationError as e:
            return skip("too_few", str(e))
        if not np.all(np.isfinite(full)):
            return skip("not_drift", "the shift could not be fitted")
        after = _median_error(self.model, left, right, targets, full)
        if not after <= before * (2.0 / 3.0):
            return skip("not_drift", f"a common pupil shift explains too little ({before:.1f} -> {after:.1f} cm)")
        old = self._offset.copy()
        new = old + p.blend * (full - old)
        norm = float(np.linalg.norm(new))
        bounded = norm > p.max_shift_px
        if bounded:
            new = new * (p.max_shift_px / norm)
        self._set(new)
        self.updated_t_s = t_s
        self.updates += 1
        step = new - old
        return DriftUpdate(
            t_s,
            source,
            self.offset_px,
            (float(step[0]), float(step[1])),
            before,
            _median_error(self.model, left, right, targets, new),
            len(valid),
            bounded,
        )

    def _set(self, offset: np.ndarray) -> None:
        self._offset = np.asarray(offset, dtype=np.float64).reshape(2)
        self._mapper = Recentred(self.model, self._offset)

    def reset(self) -> None:
        self._set(np.zeros(2))
        self.updated_t_s = None
        self.updates = 0

    # -- display --------------------------------------------------------------------------
    def correction_cm(self, sample: BinocularSample | None = None) -> float:
        """How far the correction moves the estimate at ``sample``'s pupils (default: the last
        sample with both) [cm]; 0 with no correction or no sample yet."""
        s = sample or self._last
        if s is None or not self._offset.any():
            return 0.0
        raw = self.model.predict_one(s)
        corrected = self._mapper.predict_one(s)
        if raw is None or corrected is None:
            return 0.0
        d = raw.xyz_cm.distance_to(corrected.xyz_cm)
        return d if math.isfinite(d) else 0.0

    def state(self) -> DriftState:
        return DriftState(
            True,
            "learns from confirmed grasps and pursuit of the moving gripper",
            self.offset_px,
            self.correction_cm(),
            self.updated_t_s,
            self.updates,
        )


def drift_off(note: str) -> DriftState:
    """The state shown when live drift correction is not running, and why."""
    return DriftState(False, note, (0.0, 0.0), 0.0, None, 0)


def _median_error(
    model: GPCalibration | PolynomialCalibration,
    left: np.ndarray,
    right: np.ndarray,
    targets: np.ndarray,
    offset: np.ndarray,
) -> float:
    m, _ = model.predict(left - offset, right - offset)
    return float(np.linalg.norm(np.median(m - targets, axis=0)))


def _best_lag(t: np.ndarray, arm: np.ndarray, est: np.ndarray, max_lag_s: float) -> tuple[float, float]:
    """The pursuit lag (0..``max_lag_s``) at which the estimate's position along the gripper's
    main direction of travel correlates best with the gripper's, and that correlation (0 when
    the estimate moves against the gripper)."""
    centred = arm - arm.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axis = vt[0]
    best = (0.0, -1.0)
    for lag in np.linspace(0.0, max_lag_s, 9):
        a = np.interp(t - lag, t, centred @ axis)
        e = (est - est.mean(axis=0)) @ axis
        if np.std(a) == 0 or np.std(e) == 0:
            continue
        c = float(np.corrcoef(a, e)[0, 1])
        if c > best[1]:
            best = (float(lag), c)
    # The direction of travel: the estimate's displacement agrees with the gripper's.
    d_arm, d_est = arm[-1] - arm[0], est[-1] - est[0]
    n = float(np.linalg.norm(d_arm) * np.linalg.norm(d_est))
    if n == 0 or float(d_arm @ d_est) / n < 0.7:
        return best[0], 0.0
    return best
