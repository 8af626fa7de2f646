"""Chapter 3 controllers for the classical SMIB: nonlinear GPC/NMPC, direct feedback
linearization and LQR, on the design model (3.16)/(3.23)/(3.36)."""
from tcsc_control.smib.model import SmibDesignModel, measured_state  # noqa: F401
