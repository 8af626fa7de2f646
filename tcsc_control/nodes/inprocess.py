"""Simulator → channel → controller nodes spun in one process over localhost DDS.

The wide-area delay study's ROS variant: the simulator node (lockstep), a ``tcsc_channel`` relay
that delays and drops measurements and delays commands, and a coordinated-controller node in the
``/remote`` namespace, as three nodes of one executor. Returns what the simulator recorded.
"""
from __future__ import annotations

import os
import time
from typing import Any

from tcsc_ros.env import apply_network_defaults


def _parameters(values: dict[str, Any]) -> list:
    from rclpy.parameter import Parameter

    return [Parameter(k, value=v) for k, v in values.items()]


def run_channel_chain(grid: dict[str, Any], policy: str, *, namespace: str, trajectory_out: str,
                      meas_delay_samples: int = 0, meas_loss: float = 0.0, cmd_delay_samples: int = 0,
                      seed: int = 0, timeout_s: float = 300.0, auth_key_file: str | None = None,
                      channel_params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one scenario through the three nodes until the simulator is done (or ``timeout_s``).

    ``grid``: the simulator's grid parameters (case, fault_bus, fault_cycles, duration_s), also
    given to the controller as its design model. ``auth_key_file``: authenticated messages on
    every hop (msg_defs.auth; the three nodes get the key and one fresh nonce, as tcsc_scenario
    gives them; the relay verifies and re-tags). ``channel_params``: further relay parameters
    (noise, jitter, ...). Returns ``{history, counters, controller_timeouts, channel_counters,
    controller_counters}`` (the simulator's per-sample history and counters, the relay's count of
    commands that never came, the relay's and the controller's counters).
    """
    apply_network_defaults()
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from tcsc_control.channel.channel_node import ChannelNode
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    security: dict[str, Any] = {}
    if auth_key_file:
        from msg_defs.auth import load_key_file, new_nonce

        load_key_file(auth_key_file)   # refuse a bad key file before any node starts
        security = {'auth_key_file': str(auth_key_file), 'auth_nonce': new_nonce()}
    ctx = Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    nodes = []
    try:
        # trajectory_out: the node keeps its per-sample history only when it writes it
        sim = SimulatorNode(context=ctx, namespace=namespace, parameter_overrides=_parameters(dict(
            grid, mode='lockstep', trajectory_out=trajectory_out, **security)))
        relay = ChannelNode(context=ctx, namespace=namespace, parameter_overrides=_parameters(
            {'meas_delay_samples': int(meas_delay_samples), 'meas_loss': float(meas_loss),
             'cmd_delay_samples': int(cmd_delay_samples), 'seed': int(seed), **(channel_params or {}),
             **security}))
        node = CoordinatedControllerNode(context=ctx, namespace=namespace + '/remote',
                                         parameter_overrides=_parameters(dict(grid, policy=policy, **security)))
        nodes = [sim, relay, node]
        for n in nodes:
            ex.add_node(n)
        deadline = time.monotonic() + timeout_s
        while not sim.done and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        return {'history': list(sim.session.history), 'counters': sim.counters(),
                'controller_timeouts': relay.controller_timeouts, 'channel_counters': relay.counters(),
                'controller_counters': node.counters()}
    finally:
        for n in nodes:
            ex.remove_node(n)
            n.destroy_node()
        rclpy.shutdown(context=ctx)


def unique_namespace(tag: str, index: int) -> str:
    """A namespace no other process of this host uses at the same time."""
    return f'/{tag}{os.getpid()}_{index}'
