"""The node runtime shared by every tcsc_wac node: start-up, executor, parameters, diagnostics.

``msg_defs`` holds the wire contract only; this package holds what it takes to run a node
(``runtime``) and the network defaults every rclpy process gets (``env``).
"""
