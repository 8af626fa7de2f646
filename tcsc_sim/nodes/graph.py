"""The simulator's start condition read from the ROS graph (the rule itself is ROS-free:
``tcsc_sim.stepping.ready_to_start``)."""
from __future__ import annotations

from typing import Any, Sequence

from tcsc_sim.stepping import ready_to_start


def start_condition(node, sub_cmd, measurement_pubs: Sequence[Any], event_pub, allow,
                    wait_for_nodes: set[str], relay_nodes: set[str]) -> bool:
    """``ready_to_start`` with the command publishers of ``sub_cmd``, the listeners of the node's
    publishers and, with ``relay_nodes``, the topics the relays publish and the controllers read."""
    try:
        commanders = [(i.node_namespace, i.node_name)
                      for i in node.get_publishers_info_by_topic(sub_cmd.topic_name)]
        topics = [({(i.node_namespace, i.node_name) for i in node.get_subscriptions_info_by_topic(p.topic_name)},
                   p.get_subscription_count(), p is event_pub) for p in [*measurement_pubs, event_pub]]
        outputs: set[str] = set()
        inputs: dict[tuple[str, str], set[str]] = {}
        if relay_nodes:
            for name, ns in node.get_node_names_and_namespaces():
                if name in relay_nodes:
                    outputs |= {t for t, _ in node.get_publisher_names_and_types_by_node(name, ns)}
            for c in commanders:
                inputs[c] = {t for t, _ in node.get_subscriber_names_and_types_by_node(c[1], c[0])}
        matched = sub_cmd.get_publisher_count()
    except Exception:  # noqa: BLE001 — a node not (or no longer) in the graph, shutdown
        return False
    return ready_to_start(commanders, matched, lambda n, ns: allow.everything or allow.allows(n, ns),
                          topics, wait_for_nodes, relay_nodes, outputs, inputs)
