"""tcsc_control: controllers (NMPC, LQR, coordinated, DFL, bilinear STC) and studies (no ROS)."""
