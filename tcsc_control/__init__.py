"""tcsc_control: controllers (NMPC, LQR, coordinated, DFL, bilinear STC), studies, and the ROS nodes
that run them (``nodes``, ``bag``, ``channel``); the controllers and studies import no ROS."""
