"""The calibration tests' synthetic participant, for the wheel's calibration round trip."""

from tests.calibration.conftest import params, recording, rows, trajectory, validation

__all__ = ["params", "recording", "rows", "trajectory", "validation"]
