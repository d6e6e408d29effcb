"""The live hookup in simulated time: VergenceSystem.start_recording / stop_recording."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.geometry import Standardizer
from backend.config import Settings
from backend.errors import ConflictError
from backend.recording import read_stream, read_stream_report
from backend.runtime.system import VergenceSystem
from backend.study.store import Store

pytestmark = pytest.mark.slow


@pytest.fixture
def system(tmp_path: Path) -> Iterator[VergenceSystem]:
    settings = Settings(
        data_dir=tmp_path,
        sim={"arm_model": "builtin", "participant_seed": 11},
        server={"enable_viser": False},
    )
    store = Store(settings.resolved_database_url)
    s = VergenceSystem(settings, store)
    s.open()
    yield s
    s.close()
    store.close()


def _accepted_constant_calibration(system: VergenceSystem) -> int:
    """A participant with an accepted (constant, so deterministic) polynomial calibration."""
    participant = system.store.create_participant("REC01")
    coef = np.zeros((15, 3))
    coef[0] = system.volume.centre_cm  # every gaze sample maps to the work volume's centre
    model = PolynomialCalibration(Standardizer(np.full(4, 160.0), np.full(4, 40.0)), coef, np.full(3, 0.3))
    record = system.store.add_calibration(participant.id, "poly", model.to_bytes(), {}, 100, None)
    system.store.set_calibration_status(record.id, "accepted")
    return participant.id


def test_recording_the_simulated_system_captures_what_it_produced(
    system: VergenceSystem, tmp_path: Path
) -> None:
    directory = tmp_path / "recordings" / "session-1"
    system.step_sim(0.5)  # before the session: not recorded
    assert system.recording_directory is None
    gaze_before = system.gaze_topic.count
    system.start_recording(directory)
    assert system.recording_directory == directory
    system.record_event("note", {"text": "operator note", "value": 1.5})
    system.step_sim(2.0)
    produced = system.gaze_topic.count - gaze_before
    summary = system.stop_recording()
    assert system.recording_directory is None

    rate = system.gaze.nominal_rate_hz
    streams = summary["streams"]
    # The simulated participant has motion capture on the head: its pose is recorded too.
    assert set(streams) == {"gaze_binocular", "gaze_3d", "head_pose", "robot_state", "events"}
    assert all(s["closed"] and not s["truncated"] for s in streams.values())
    gaze = read_stream(directory / "gaze_binocular.arrows")
    assert gaze.num_rows == produced  # every published sample, none before the session
    assert abs(gaze.num_rows - rate * 2.0) <= 2
    t = gaze.column("t_s").to_numpy()
    assert 0.0 <= t[0] < 1.5 / rate and t[-1] <= 2.0 + 1e-9 and np.all(np.diff(t) > 0)
    assert streams["gaze_binocular"]["rate_hz"] == pytest.approx(rate, rel=0.02)
    assert streams["gaze_binocular"]["nominal_rate_hz"] == rate

    assert streams["gaze_3d"]["rows"] == 0  # no calibration maps gaze yet
    head = read_stream(directory / "head_pose.arrows")
    assert abs(head.num_rows - rate * 2.0) <= 2  # one pose per camera frame
    assert all(head.column("valid").to_pylist())
    assert np.all(np.abs(head.column("y_cm").to_numpy() - 75.0) < 1.0)  # the chin rest's head

    robot = read_stream_report(directory / "robot_state.arrows")
    assert robot.rows == 200  # one per 10 ms step
    assert robot.metadata["units"]["joint_0_rad"] == "rad"
    assert len([c for c in robot.table.schema.names if c.startswith("joint_")]) == len(
        system.arm.state().joint_pos_rad
    )

    events = read_stream(directory / "events.arrows").to_pylist()
    kinds = [e["kind"] for e in events]
    assert kinds[0] == "recording_started" and kinds[-1] == "recording_stopped" and "note" in kinds
    note = events[kinds.index("note")]
    assert json.loads(note["detail"]) == {"text": "operator note", "value": 1.5} and note["t_s"] == 0.0

    system.record_event("after", {})  # not recording: a no-op
    assert read_stream(directory / "events.arrows").num_rows == len(events)


def test_3d_gaze_and_cursor_events_are_recorded_only_while_a_calibration_maps_gaze(
    system: VergenceSystem, tmp_path: Path
) -> None:
    participant_id = _accepted_constant_calibration(system)
    directory = tmp_path / "session-2"
    system.start_recording(directory)
    system.step_sim(1.0)
    control_from = system.clock.now()
    system.start_control(participant_id)
    system.step_sim(2.0)
    control_to = system.clock.now()
    system.stop_control()
    system.step_sim(0.5)
    t0 = control_from - 1.0
    system.stop_recording()

    gaze = read_stream(directory / "gaze_binocular.arrows")
    g3 = read_stream_report(directory / "gaze_3d.arrows")
    assert g3.rows > 0
    t3 = g3.table.column("t_s").to_numpy()
    assert t3[0] > control_from - t0 and t3[-1] <= control_to - t0 + 1e-9
    assert np.all(np.diff(t3) > 0)
    # One 3-D point per valid binocular sample of the control window, at the same times.
    tg = gaze.column("t_s").to_numpy()
    both = np.asarray(gaze.column("left_valid").to_pylist()) & np.asarray(
        gaze.column("right_valid").to_pylist()
    )
    # (the sample stamped at control_from itself was delivered before control started)
    in_window = (tg > control_from - t0 + 1e-9) & (tg <= control_to - t0 + 1e-9)
    np.testing.assert_array_equal(t3, tg[both & in_window])
    centre = system.volume.centre_cm
    assert g3.table.column("x_cm").to_numpy() == pytest.approx(np.full(g3.rows, centre.x))
    assert g3.table.column("sd_z_cm").to_numpy() == pytest.approx(np.full(g3.rows, 0.3))

    kinds = read_stream(directory / "events.arrows").column("kind").to_pylist()
    assert kinds.index("control_started") < kinds.index("control_stopped")
    # The constant gaze point is a long fixation: the cursor moves the arm there.
    assert "move" in kinds


def test_session_time_starts_at_the_given_origin(system: VergenceSystem, tmp_path: Path) -> None:
    system.step_sim(0.5)
    system.start_recording(tmp_path / "s", session_t0_s=system.clock.now() - 0.25)
    system.step_sim(0.5)
    system.stop_recording()
    t = read_stream(tmp_path / "s" / "robot_state.arrows").column("t_s").to_numpy()
    assert t[0] == pytest.approx(0.26) and t[-1] == pytest.approx(0.75)


def test_recording_refusals(system: VergenceSystem, tmp_path: Path) -> None:
    with pytest.raises(ConflictError, match="no recording"):
        system.stop_recording()
    system.start_recording(tmp_path / "a")
    with pytest.raises(ConflictError, match="already running"):
        system.start_recording(tmp_path / "b")
    system.step_sim(0.1)
    system.stop_recording()
    # A directory that already holds a session's streams is never recorded over.
    with pytest.raises(ConflictError, match="never overwritten"):
        system.start_recording(tmp_path / "a")
    assert system.recording_directory is None
    assert read_stream(tmp_path / "a" / "gaze_binocular.arrows").num_rows > 0


def test_closing_the_system_finishes_the_recording(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    store = Store(settings.resolved_database_url)
    s = VergenceSystem(settings, store)
    s.open()
    s.start_recording(tmp_path / "s")
    s.step_sim(0.2)
    s.close()
    store.close()
    report = read_stream_report(tmp_path / "s" / "gaze_binocular.arrows")
    assert report.closed and report.rows > 0
