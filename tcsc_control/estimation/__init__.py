"""State estimation from synchrophasors (issue 18): rotor angles and speeds from PMU frames, and
the closed loop on estimates. ROS-free; see docs/pmu.md."""
from tcsc_control.estimation.rotor_angles import Estimate, RotorAngleEstimator, observability

__all__ = ['Estimate', 'RotorAngleEstimator', 'observability']
