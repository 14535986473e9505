"""UDP datagrams out of packet captures (pcapng and classic pcap files).

A small reader written here rather than a dependency: both formats are short, stable
specifications (the pcapng IETF draft and the libpcap file format), and all we need from them is
"every UDP payload with its capture time and its addresses". The PyPI choices either parse every
protocol into objects (scapy: slow to import and read, far more than we need) or leave pcapng
block handling to the caller (dpkt's pcapng support covers only part of the block types), so
neither would make this module much shorter.

What is understood:

- pcapng: Section Header (either byte order, several sections per file), Interface Description
  (link type, ``if_tsresol``, ``if_tsoffset``), Enhanced Packet, Simple Packet and the obsolete
  Packet block; other blocks are skipped by their length.
- classic pcap: microsecond and nanosecond magic numbers, either byte order.
- link layers: Ethernet (with 802.1Q/802.1ad VLAN tags), BSD loopback/null, raw IP,
  Linux cooked capture v1 and v2.
- IPv4 (with fragment reassembly: NatNet frames larger than the MTU arrive fragmented) and IPv6
  without extension headers other than hop-by-hop, routing and destination options.

Timestamps are integer nanoseconds since the Unix epoch, as the capture recorded them.
"""

from __future__ import annotations

import os
import socket
import struct
from collections.abc import Iterator
from contextlib import nullcontext
from dataclasses import dataclass
from typing import BinaryIO

__all__ = ["PcapError", "UdpDatagram", "read_udp"]


class PcapError(ValueError):
    """The file is not a pcap/pcapng capture, or its block structure is broken."""


@dataclass(frozen=True, slots=True)
class UdpDatagram:
    """One UDP datagram of a capture.

    Attributes:
        time_ns: capture time in nanoseconds since the Unix epoch.
        src, dst: (IP address, port) of sender and receiver.
        payload: the UDP payload (as much of it as the capture kept).
        truncated: True if the capture's snap length cut the payload short.
    """

    time_ns: int
    src: tuple[str, int]
    dst: tuple[str, int]
    payload: bytes
    truncated: bool = False


# Link types (tcpdump.org/linktypes) → (offset of the ethertype, None: the IP version nibble
# decides; offset of the IP header). Ethernet's ethertype follows its VLAN tags, if any.
_LINK_ETHERNET = 1
_LINKS: dict[int, tuple[int | None, int]] = {
    0: (None, 4),  # BSD loopback/null
    1: (12, 14),  # Ethernet
    101: (None, 0),  # raw IP
    108: (None, 4),  # OpenBSD loopback
    113: (14, 16),  # Linux cooked capture v1
    228: (None, 0),  # raw IPv4
    229: (None, 0),  # raw IPv6
    276: (0, 20),  # Linux cooked capture v2
}
_ETH_IPV4 = 0x0800
_ETH_IPV6 = 0x86DD
_ETH_VLAN = (0x8100, 0x88A8, 0x9100)
_IPPROTO_UDP = 17

_PCAPNG_SHB = b"\x0a\x0d\x0d\x0a"  # the same bytes in either byte order
_PCAPNG_IDB = 0x00000001
_PCAPNG_PB = 0x00000002  # obsolete Packet Block
_PCAPNG_SPB = 0x00000003
_PCAPNG_EPB = 0x00000006
_BYTE_ORDERS = {b"\x4d\x3c\x2b\x1a": "<", b"\x1a\x2b\x3c\x4d": ">"}  # section header magic
_PCAP_MAGICS = {0xA1B2C3D4: 1_000, 0xA1B23C4D: 1}  # classic pcap: ns per timestamp fraction

_MAX_PENDING_FRAGMENTS = 256  # datagrams under reassembly before the oldest is dropped


@dataclass(slots=True)
class _Interface:
    link_type: int
    ts_per_s: int = 1_000_000  # timestamp units per second (if_tsresol)
    ts_offset_s: int = 0

    def to_ns(self, ticks: int) -> int:
        return (ticks * 1_000_000_000) // self.ts_per_s + self.ts_offset_s * 1_000_000_000


@dataclass(slots=True)
class _Fragments:
    parts: dict[int, bytes]
    total: int | None = None


class _Reassembler:
    """IPv4 fragment reassembly keyed by (src, dst, protocol, identification)."""

    def __init__(self) -> None:
        self._pending: dict[tuple[bytes, bytes, int, int], _Fragments] = {}

    def add(
        self, key: tuple[bytes, bytes, int, int], offset: int, more: bool, data: bytes
    ) -> bytes | None:
        entry = self._pending.get(key)
        if entry is None:
            if len(self._pending) >= _MAX_PENDING_FRAGMENTS:
                self._pending.pop(next(iter(self._pending)))
            entry = self._pending[key] = _Fragments(parts={})
        entry.parts[offset] = data
        if not more:
            entry.total = offset + len(data)
        if entry.total is None:
            return None
        out = bytearray()
        for off in sorted(entry.parts):
            if off > len(out):
                return None  # a hole: wait for more fragments
            part = entry.parts[off]
            out[off : off + len(part)] = part
        if len(out) < entry.total:
            return None
        del self._pending[key]
        return bytes(out[: entry.total])


def read_udp(source: str | os.PathLike[str] | BinaryIO) -> Iterator[UdpDatagram]:
    """Yield every UDP datagram of a pcapng or pcap capture, in file order.

    ``source`` is a path or a binary file object. Packets that are not UDP over IPv4/IPv6, or
    whose headers the capture truncated, are skipped. Raises :class:`PcapError` for a file that
    is neither format or whose block structure is broken.
    """
    with open(source, "rb") if isinstance(source, str | os.PathLike) else nullcontext(source) as f:
        head = f.read(4)
        if len(head) < 4:
            raise PcapError("file too short for a capture")
        reasm = _Reassembler()
        packets = _pcapng_packets(f, head) if head == _PCAPNG_SHB else _pcap_packets(f, head)
        for link_type, time_ns, data, orig_len in packets:
            dgram = _udp_from_link(link_type, time_ns, data, orig_len, reasm)
            if dgram is not None:
                yield dgram


def _read_exact(f: BinaryIO, n: int, what: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise PcapError(f"truncated {what}: wanted {n} bytes, got {len(data)}")
    return data


# --- pcapng ------------------------------------------------------------------------------------


def _pcapng_packets(f: BinaryIO, head: bytes) -> Iterator[tuple[int, int, bytes, int]]:
    """(link type, time ns, captured bytes, original length) per packet block."""
    interfaces: list[_Interface] = []
    endian = "<"
    raw_type = head
    while raw_type:
        if len(raw_type) < 4:
            raise PcapError("truncated pcapng block header")
        raw_len = _read_exact(f, 4, "pcapng block length")
        rest = b""
        if raw_type == _PCAPNG_SHB:  # a new section: its byte-order magic sets the endianness
            rest = _read_exact(f, 4, "pcapng section header")
            if rest not in _BYTE_ORDERS:
                raise PcapError("bad pcapng byte-order magic")
            endian, interfaces = _BYTE_ORDERS[rest], []
        block_type, total = struct.unpack(endian + "II", raw_type + raw_len)
        if total < (28 if rest else 12) or total % 4:
            raise PcapError(f"bad pcapng block length {total} (block type {block_type:#x})")
        rest += _read_exact(f, total - 8 - len(rest), "pcapng block body")
        body, trailer = rest[:-4], rest[-4:]
        if struct.unpack(endian + "I", trailer)[0] != total:
            raise PcapError("pcapng block trailer does not match its length")
        raw_type = f.read(4)

        if block_type == _PCAPNG_IDB:
            interfaces.append(_parse_idb(body, endian))
        elif block_type in (_PCAPNG_EPB, _PCAPNG_PB):
            name = "enhanced packet block" if block_type == _PCAPNG_EPB else "packet block"
            if len(body) < 20:
                raise PcapError(f"short {name}")
            layout = "5I" if block_type == _PCAPNG_EPB else "H2xIIII"  # PB: u16 id, u16 drops
            if_id, ts_hi, ts_lo, cap_len, orig_len = struct.unpack_from(endian + layout, body)
            iface = _interface(interfaces, if_id)
            if 20 + cap_len > len(body):
                raise PcapError(f"{name} shorter than its captured length")
            data = body[20 : 20 + cap_len]
            yield iface.link_type, iface.to_ns((ts_hi << 32) | ts_lo), data, orig_len
        elif block_type == _PCAPNG_SPB:
            if len(body) < 4:
                raise PcapError("short simple packet block")
            (orig_len,) = struct.unpack_from(endian + "I", body)
            iface = _interface(interfaces, 0)
            data = body[4 : 4 + min(orig_len, len(body) - 4)]
            yield iface.link_type, 0, data, orig_len
        # any other block (name resolution, statistics, custom, ...) is skipped


def _interface(interfaces: list[_Interface], if_id: int) -> _Interface:
    if if_id >= len(interfaces):
        raise PcapError(f"packet refers to interface {if_id}, which was never described")
    return interfaces[if_id]


def _parse_idb(body: bytes, endian: str) -> _Interface:
    if len(body) < 8:
        raise PcapError("short interface description block")
    link_type, _reserved, _snaplen = struct.unpack_from(endian + "HHI", body)
    iface = _Interface(link_type=link_type)
    pos = 8
    while pos + 4 <= len(body):
        code, length = struct.unpack_from(endian + "HH", body, pos)
        pos += 4
        value = body[pos : pos + length]
        pos += (length + 3) & ~3
        if code == 0:  # opt_endofopt
            break
        if code == 9 and length >= 1:  # if_tsresol: a negative power of 2 or of 10
            r = value[0]
            iface.ts_per_s = 1 << (r & 0x7F) if r & 0x80 else 10**r
        elif code == 14 and length == 8:  # if_tsoffset, seconds
            iface.ts_offset_s = struct.unpack(endian + "q", value)[0]
    return iface


# --- classic pcap ------------------------------------------------------------------------------


def _pcap_packets(f: BinaryIO, head: bytes) -> Iterator[tuple[int, int, bytes, int]]:
    endian = next((e for e in "<>" if struct.unpack(e + "I", head)[0] in _PCAP_MAGICS), None)
    if endian is None:
        raise PcapError("not a pcap or pcapng file (unknown magic number)")
    frac_ns = _PCAP_MAGICS[struct.unpack(endian + "I", head)[0]]
    rest = _read_exact(f, 20, "pcap file header")
    _vmaj, _vmin, _zone, _sigfigs, _snaplen, network = struct.unpack(endian + "HHiIII", rest)
    link_type = network & 0x0FFFFFFF  # the top bits may carry FCS information
    record = struct.Struct(endian + "IIII")
    while True:
        hdr = f.read(16)
        if not hdr:
            return
        if len(hdr) < 16:
            raise PcapError("truncated pcap record header")
        ts_s, ts_frac, cap_len, orig_len = record.unpack(hdr)
        data = _read_exact(f, cap_len, "pcap record")
        yield link_type, ts_s * 1_000_000_000 + ts_frac * frac_ns, data, orig_len


# --- link, network and transport layers --------------------------------------------------------


def _udp_from_link(
    link_type: int, time_ns: int, data: bytes, orig_len: int, reasm: _Reassembler
) -> UdpDatagram | None:
    lost = max(0, orig_len - len(data))  # bytes the snap length cut off the end
    if link_type not in _LINKS:
        return None
    type_at, pos = _LINKS[link_type]
    if len(data) < pos:
        return None
    ethertype = 0 if type_at is None else struct.unpack_from(">H", data, type_at)[0]
    while link_type == _LINK_ETHERNET and ethertype in _ETH_VLAN:
        if len(data) < pos + 4:
            return None
        ethertype = struct.unpack_from(">H", data, pos + 2)[0]
        pos += 4
    ip = data[pos:]
    if not ip:
        return None
    version = ip[0] >> 4
    if ethertype == _ETH_IPV4 or (ethertype == 0 and version == 4):
        return _udp_from_ipv4(time_ns, ip, lost, reasm)
    if ethertype == _ETH_IPV6 or (ethertype == 0 and version == 6):
        return _udp_from_ipv6(time_ns, ip, lost)
    return None


def _udp_from_ipv4(time_ns: int, ip: bytes, lost: int, reasm: _Reassembler) -> UdpDatagram | None:
    if len(ip) < 20 or ip[0] >> 4 != 4:
        return None
    ihl = (ip[0] & 0x0F) * 4
    total_len, ident, frag, _ttl, proto = struct.unpack_from(">HHHBB", ip, 2)
    if proto != _IPPROTO_UDP or ihl < 20 or len(ip) < ihl:
        return None
    src, dst = ip[12:16], ip[16:20]
    body = ip[ihl:total_len] if total_len >= ihl else ip[ihl:]
    offset = (frag & 0x1FFF) * 8
    more = bool(frag & 0x2000)
    if offset or more:
        if lost:
            return None  # cannot reassemble a fragment the capture cut short
        whole = reasm.add((src, dst, proto, ident), offset, more, body)
        if whole is None:
            return None
        body, lost = whole, 0
    return _udp(time_ns, socket.inet_ntoa(src), socket.inet_ntoa(dst), body, lost)


def _udp_from_ipv6(time_ns: int, ip: bytes, lost: int) -> UdpDatagram | None:
    if len(ip) < 40:
        return None
    next_header = ip[6]
    pos = 40
    while next_header in (0, 43, 60):  # hop-by-hop, routing, destination options
        if len(ip) < pos + 2:
            return None
        next_header, ext_len = ip[pos], (ip[pos + 1] + 1) * 8
        pos += ext_len
    if next_header != _IPPROTO_UDP:
        return None
    src = socket.inet_ntop(socket.AF_INET6, ip[8:24])
    dst = socket.inet_ntop(socket.AF_INET6, ip[24:40])
    return _udp(time_ns, src, dst, ip[pos:], lost)


def _udp(time_ns: int, src: str, dst: str, seg: bytes, lost: int) -> UdpDatagram | None:
    if len(seg) < 8:
        return None
    sport, dport, length = struct.unpack_from(">HHH", seg)
    end = length if length >= 8 else len(seg)  # length 0: jumbogram or unset; take what we have
    payload = seg[8:end]
    truncated = lost > 0 or end > len(seg)
    return UdpDatagram(time_ns, (src, sport), (dst, dport), payload, truncated)
