"""Framing of a C37.118.2 byte stream (TCP): arbitrary chunks in, whole CRC-checked frames out.

:class:`FrameReader` looks for SYNC (0xAA followed by a frame type 0-5 and version 1 or 2), reads
FRAMESIZE, waits for the whole frame and checks CHK.  Anything that fails (garbage, a FRAMESIZE
outside ``[16, max_frame_size]``, a CRC mismatch) costs one byte: the reader drops the 0xAA and
searches again from the next byte, so it resynchronizes on the first real frame after garbage.
Memory is bounded: at most one incomplete candidate frame (< ``max_frame_size`` bytes) is kept
between calls.  A false SYNC in garbage (0xAA and a plausible header with a large FRAMESIZE) does
not stall the stream: while the candidate is incomplete the reader looks ahead, and a complete
CRC-valid frame later in the buffer makes it abandon the candidate (``false_syncs``).

:class:`StreamDecoder` adds decoding: it remembers the latest configuration frame of each stream
IDCODE and decodes data frames with it; frames that cannot be decoded are counted and kept in
``errors`` (the last ``max_errors``), never raised, so one bad frame does not stop a stream.
"""
from __future__ import annotations

from collections import deque
from typing import Iterable, Iterator, Optional

from tcsc_control.c37118.crc import crc_ccitt
from tcsc_control.c37118.frames import (CHK_SIZE, MAX_FRAME_SIZE, MIN_FRAME_SIZE,
                                        SUPPORTED_VERSIONS, SYNC_BYTE, ConfigFrame, Frame,
                                        FrameError, FrameType, decode)

_SYNC = bytes([SYNC_BYTE])


class FrameReader:
    """Split a byte stream into whole frames (each still ``bytes``, CRC verified)."""

    MAX_LOOKAHEAD_CANDIDATES = 32

    def __init__(self, max_frame_size: int = MAX_FRAME_SIZE):
        if not MIN_FRAME_SIZE <= max_frame_size <= MAX_FRAME_SIZE:
            raise ValueError(f'max_frame_size must be in [{MIN_FRAME_SIZE}, {MAX_FRAME_SIZE}]')
        self.max_frame_size = max_frame_size
        self._buf = bytearray()
        self._cands: list[int] = []  # later SYNC positions with a plausible header, incomplete
        self._scan_from = 1          # lookahead has judged the SYNC candidates before this offset
        self.frames = 0              # whole frames returned
        self.discarded_bytes = 0     # bytes dropped while searching for SYNC
        self.crc_errors = 0          # candidates whose CHK did not match
        self.false_syncs = 0         # incomplete candidates abandoned for a later valid frame

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a frame."""
        return len(self._buf)

    def _consume(self, n: int) -> None:
        del self._buf[:n]
        self._cands = [c - n for c in self._cands if c - n > 0]
        self._scan_from = max(1, self._scan_from - n)

    def _drop(self, n: int) -> None:
        self._consume(n)
        self.discarded_bytes += n

    def _plausible_size(self, pos: int) -> int:
        """FRAMESIZE of a plausible header at ``pos`` (4 bytes available), else 0."""
        buf = self._buf
        b1 = buf[pos + 1]
        size = (buf[pos + 2] << 8) | buf[pos + 3]
        if (b1 & 0x80 or (b1 >> 4) > FrameType.CFG3 or (b1 & 0x0F) not in SUPPORTED_VERSIONS
                or not MIN_FRAME_SIZE <= size <= self.max_frame_size):
            return 0
        return size

    def _crc_ok(self, pos: int, size: int) -> bool:
        buf = self._buf
        chk = (buf[pos + size - 2] << 8) | buf[pos + size - 1]
        return crc_ccitt(memoryview(buf)[pos:pos + size - CHK_SIZE]) == chk

    def _lookahead(self) -> int:
        """Offset of a later complete, CRC-valid frame inside the buffer, or 0.

        While the candidate at offset 0 is incomplete, a false SYNC with a large FRAMESIZE
        (garbage) would otherwise stall the stream until that many bytes arrived."""
        buf = self._buf
        pos = self._scan_from
        while len(self._cands) < self.MAX_LOOKAHEAD_CANDIDATES:
            pos = buf.find(_SYNC, pos, max(pos, len(buf) - 3))
            if pos < 0:
                pos = max(self._scan_from, len(buf) - 3)
                break
            if self._plausible_size(pos):
                self._cands.append(pos)
            pos += 1
        self._scan_from = max(self._scan_from, pos)
        keep = []
        found = 0
        for c in self._cands:
            size = self._plausible_size(c)
            if found or c + size > len(buf):
                keep.append(c)
            elif self._crc_ok(c, size):
                found = c
            # complete and CRC-invalid: forget it
        self._cands = keep
        return found

    def feed(self, chunk: bytes) -> list[bytes]:
        """Add a chunk; return the frames it completed, in stream order."""
        self._buf += chunk
        buf = self._buf
        out: list[bytes] = []
        while buf:
            i = buf.find(_SYNC)
            if i < 0:
                self._drop(len(buf))
                break
            if i:
                self._drop(i)
            if len(buf) < 4:
                break
            size = self._plausible_size(0)
            if not size:
                self._drop(1)
                continue
            if len(buf) < size:
                j = self._lookahead()
                if not j:
                    break
                self.false_syncs += 1
                self._drop(j)
                continue
            if not self._crc_ok(0, size):
                self.crc_errors += 1
                self._drop(1)
                continue
            out.append(bytes(buf[:size]))
            self._consume(size)
        self.frames += len(out)
        return out

    def iter_frames(self, chunks: Iterable[bytes]) -> Iterator[bytes]:
        """Yield the frames of a sequence of chunks."""
        for chunk in chunks:
            yield from self.feed(chunk)


class StreamDecoder:
    """A :class:`FrameReader` that decodes, tracking the latest configuration per stream IDCODE."""

    def __init__(self, max_frame_size: int = MAX_FRAME_SIZE,
                 configs: Optional[Iterable[ConfigFrame]] = None, max_errors: int = 100):
        self.reader = FrameReader(max_frame_size)
        self.configs: dict[int, ConfigFrame] = {c.idcode: c for c in (configs or ())}
        self.errors: deque[FrameError] = deque(maxlen=max_errors)
        self.error_count = 0

    def feed(self, chunk: bytes) -> list[Frame]:
        out: list[Frame] = []
        for raw in self.reader.feed(chunk):
            idcode = (raw[4] << 8) | raw[5]
            try:
                frame = decode(raw, self.configs.get(idcode),
                               max_frame_size=self.reader.max_frame_size)
            except FrameError as e:
                self.errors.append(e)
                self.error_count += 1
                continue
            if isinstance(frame, ConfigFrame) and frame.frame_type == FrameType.CFG2:
                self.configs[frame.idcode] = frame
            out.append(frame)
        return out
