"""Recording and analysis of runs as rosbag2 (mcap, metadata v9, CDR).

- ``writer``: ROS-free bag writer (rosbags) and the threaded writer the recorder node uses.
- ``reader``: reads a bag back through msg_defs into a :class:`reader.RunData`.
- ``run_metrics``: the per-run metrics (computed with ``tcsc_sim.routines.metrics``).
- ``plots``: figures of one or several runs.
- ``analyze``: the ``tcsc_analyze`` command.
- ``recorder_node``: the ``tcsc_recorder`` ROS 2 node (the only module here that imports rclpy).
"""
from tcsc_control.bag.errors import (BagContentError, BagError, BagExistsError, BagReadError,
                                     BagWriteError)

__all__ = ['BagContentError', 'BagError', 'BagExistsError', 'BagReadError', 'BagWriteError']
