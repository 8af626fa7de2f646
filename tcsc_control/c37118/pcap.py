"""Write a C37.118 TCP conversation to a classic libpcap file (pure stdlib, no capture).

Frames written here can be opened in Wireshark/tshark (``-d tcp.port==4712,synphasor``) to check a
codec or to look at a recorded exchange.  The Ethernet, IPv4 and TCP headers are synthetic but
complete: correct lengths, IPv4 header checksum and TCP checksum over the pseudo-header.
"""
from __future__ import annotations

import ipaddress
import struct
from dataclasses import dataclass
from typing import BinaryIO, Iterable, Union

C37118_TCP_PORT = 4712           # customary port (not IANA registered)

_ETH_TYPE_IPV4 = 0x0800
_TCP_FIN, _TCP_SYN, _TCP_PSH, _TCP_ACK = 0x01, 0x02, 0x08, 0x10
_MAX_PAYLOAD = 65535 - 20 - 20


def internet_checksum(data: bytes) -> int:
    """RFC 1071 one's-complement sum of 16-bit words."""
    if len(data) % 2:
        data += b'\0'
    total = sum(struct.unpack(f'>{len(data) // 2}H', data))
    while total >> 16:
        total = (total & 0xFFFF) + (total >> 16)
    return ~total & 0xFFFF


@dataclass(frozen=True)
class Segment:
    """``payload`` sent by the server (PMU/PDC, port 4712) if ``from_server`` else the client."""
    from_server: bool
    payload: bytes
    time: float = 0.0            # seconds after the session start


def _tcp_packet(src: bytes, dst: bytes, sport: int, dport: int, seq: int, ack: int, flags: int,
                payload: bytes, ip_id: int) -> bytes:
    tcp_len = 20 + len(payload)
    tcp = struct.pack('>HHIIBBHHH', sport, dport, seq & 0xFFFFFFFF, ack & 0xFFFFFFFF, 5 << 4, flags,
                      65535, 0, 0)
    pseudo = src + dst + struct.pack('>BBH', 0, 6, tcp_len)
    csum = internet_checksum(pseudo + tcp + payload)
    tcp = tcp[:16] + struct.pack('>H', csum) + tcp[18:]
    ip = struct.pack('>BBHHHBBH4s4s', 0x45, 0, 20 + tcp_len, ip_id & 0xFFFF, 0x4000, 64, 6, 0, src,
                     dst)
    ip = ip[:10] + struct.pack('>H', internet_checksum(ip)) + ip[12:]
    return ip + tcp + payload


def write_tcp_session(out: Union[str, BinaryIO], segments: Iterable[Segment],
                      client: tuple[str, int] = ('127.0.0.1', 50123),
                      server: tuple[str, int] = ('127.0.0.2', C37118_TCP_PORT),
                      start: float = 1_700_000_000.0) -> int:
    """Write handshake, ``segments`` (each one TCP segment) and FIN/ACK; return the packet count."""
    c_ip, s_ip = ipaddress.IPv4Address(client[0]).packed, ipaddress.IPv4Address(server[0]).packed
    c_mac, s_mac = b'\x02\x00\x00\x00\x00\x01', b'\x02\x00\x00\x00\x00\x02'
    seq = {True: 0x10000000, False: 0x20000000}       # keyed by from_server
    packets: list[tuple[float, bytes]] = []
    ip_id = [1]

    def emit(t: float, from_server: bool, flags: int, payload: bytes = b'') -> None:
        if len(payload) > _MAX_PAYLOAD:
            raise ValueError(f'segment of {len(payload)} bytes does not fit one IPv4 packet')
        src, dst = (s_ip, c_ip) if from_server else (c_ip, s_ip)
        sport, dport = (server[1], client[1]) if from_server else (client[1], server[1])
        smac, dmac = (s_mac, c_mac) if from_server else (c_mac, s_mac)
        ack = seq[not from_server] if flags & _TCP_ACK else 0
        pkt = _tcp_packet(src, dst, sport, dport, seq[from_server], ack, flags, payload, ip_id[0])
        ip_id[0] += 1
        seq[from_server] += len(payload) + (1 if flags & (_TCP_SYN | _TCP_FIN) else 0)
        packets.append((start + t, dmac + smac + struct.pack('>H', _ETH_TYPE_IPV4) + pkt))

    emit(0.0, False, _TCP_SYN)
    emit(0.0, True, _TCP_SYN | _TCP_ACK)
    emit(0.0, False, _TCP_ACK)
    last = 0.0
    for s in segments:
        last = max(last, s.time)
        emit(s.time, s.from_server, _TCP_PSH | _TCP_ACK, bytes(s.payload))
    emit(last, False, _TCP_FIN | _TCP_ACK)
    emit(last, True, _TCP_FIN | _TCP_ACK)
    emit(last, False, _TCP_ACK)

    fh = open(out, 'wb') if isinstance(out, str) else out
    try:
        fh.write(struct.pack('<IHHiIII', 0xA1B2C3D4, 2, 4, 0, 0, 262144, 1))   # LINKTYPE_ETHERNET
        for t, frame in packets:
            sec = int(t)
            usec = int(round((t - sec) * 1e6))
            if usec >= 1_000_000:
                sec, usec = sec + 1, usec - 1_000_000
            fh.write(struct.pack('<IIII', sec, usec, len(frame), len(frame)) + frame)
    finally:
        if isinstance(out, str):
            fh.close()
    return len(packets)
