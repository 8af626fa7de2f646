"""No DDS packet leaves the loopback interface when rclpy runs with the package's network defaults.

A raw AF_PACKET sniffer (needs root; skipped otherwise, with the reason) listens on every
non-loopback interface while a child process runs a publisher/subscription pair with the defaults
of tcsc_ros.env.apply_network_defaults. RTPS uses UDP ports 7400 + 250·domain + offsets; any UDP packet
to a port in the RTPS range, or to the RTPS multicast group 239.255.0.1, fails the test.
"""
from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time

import pytest

RTPS_PORTS = range(7400, 7400 + 250 * 233)
RTPS_MULTICAST = '239.255.0.1'
ETH_P_ALL = 0x0003

CHILD = r'''
import time
import msg_defs
from tcsc_ros.env import apply_network_defaults
apply_network_defaults()
import rclpy
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node('isolation_probe')
got = []
node.create_subscription(Float64MultiArray, 'grid/rotor_angles', got.append, 10)
pub = node.create_publisher(Float64MultiArray, 'grid/rotor_angles', 10)
t0 = time.monotonic()
while time.monotonic() - t0 < 3.0:
    pub.publish(msg_defs.encode(msg_defs.ROTOR_ANGLES, 0.0, len(got), [0.1]))
    rclpy.spin_once(node, timeout_sec=0.02)
print('received', len(got))
node.destroy_node()
rclpy.shutdown()
'''


def dds_udp_destination(frame: bytes) -> tuple[str, int] | None:
    """(dst ip, dst port) if ``frame`` (Ethernet) is IPv4/UDP towards RTPS, else None."""
    if len(frame) < 14 + 20 + 8 or struct.unpack('!H', frame[12:14])[0] != 0x0800:
        return None
    ihl = (frame[14] & 0x0F) * 4
    if frame[14 + 9] != 17:  # not UDP
        return None
    dst_ip = socket.inet_ntoa(frame[14 + 16:14 + 20])
    dst_port = struct.unpack('!H', frame[14 + ihl + 2:14 + ihl + 4])[0]
    if dst_port in RTPS_PORTS or dst_ip == RTPS_MULTICAST:
        return dst_ip, dst_port
    return None


def _udp_frame(dst_ip: str, dst_port: int) -> bytes:
    eth = b'\x01\x00\x5e\x7f\x00\x01' + b'\x02' * 6 + struct.pack('!H', 0x0800)
    ip = struct.pack('!BBHHHBBH4s4s', 0x45, 0, 28, 0, 0, 1, 17, 0, socket.inet_aton('192.0.2.2'),
                     socket.inet_aton(dst_ip))
    return eth + ip + struct.pack('!HHHH', 50000, dst_port, 8, 0)


def test_sniffer_recognizes_rtps_packets():
    assert dds_udp_destination(_udp_frame(RTPS_MULTICAST, 7400)) == (RTPS_MULTICAST, 7400)
    assert dds_udp_destination(_udp_frame('192.0.2.9', 7911)) == ('192.0.2.9', 7911)
    assert dds_udp_destination(_udp_frame('192.0.2.9', 53)) is None


def _external_interfaces() -> list[str]:
    return [name for _, name in socket.if_nameindex() if name != 'lo']


@pytest.mark.ros
def test_no_dds_packet_on_external_interfaces():
    if not hasattr(socket, 'AF_PACKET') or os.geteuid() != 0:
        pytest.skip('the raw-socket sniffer needs Linux and root')
    socks = []
    for name in _external_interfaces():
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        try:
            s.bind((name, 0))
        except OSError:
            s.close()
            continue
        s.setblocking(False)
        socks.append((name, s))
    if not socks:
        pytest.skip('no external interface to listen on')
    env = {k: v for k, v in os.environ.items() if k != 'ROS_AUTOMATIC_DISCOVERY_RANGE'}
    child = subprocess.Popen([sys.executable, '-c', CHILD], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    leaks: list[tuple[str, str, int]] = []
    try:
        while child.poll() is None:
            for name, s in socks:
                while True:
                    try:
                        frame = s.recv(65535)
                    except OSError:  # nothing queued, or the interface is down
                        break
                    hit = dds_udp_destination(frame)
                    if hit:
                        leaks.append((name,) + hit)
            time.sleep(0.005)
    finally:
        out = child.communicate(timeout=30)[0]
        for _, s in socks:
            s.close()
    assert child.returncode == 0, out
    assert 'received' in out and not out.strip().endswith('received 0'), out
    assert not leaks, f'DDS packets left the machine: {leaks[:5]}'
