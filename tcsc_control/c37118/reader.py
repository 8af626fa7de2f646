"""Framing of a C37.118.2 byte stream (TCP): arbitrary chunks in, whole CRC-checked frames out.

:class:`FrameReader` looks for SYNC (0xAA followed by a frame type 0-5 and version 1 or 2), reads
FRAMESIZE, waits for the whole frame and checks CHK.  Anything that fails (garbage, a FRAMESIZE
outside ``[16, max_frame_size]``, a CRC mismatch) costs one byte: the reader drops the 0xAA and
searches again from the next byte, so it resynchronizes on the first real frame after garbage.
Memory is bounded: at most one incomplete candidate frame (< ``max_frame_size`` bytes) is kept
between calls.  A false SYNC inside garbage may hold the stream back until ``FRAMESIZE`` bytes
have arrived; a smaller ``max_frame_size`` bounds that delay.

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

    def __init__(self, max_frame_size: int = MAX_FRAME_SIZE):
        if not MIN_FRAME_SIZE <= max_frame_size <= MAX_FRAME_SIZE:
            raise ValueError(f'max_frame_size must be in [{MIN_FRAME_SIZE}, {MAX_FRAME_SIZE}]')
        self.max_frame_size = max_frame_size
        self._buf = bytearray()
        self.frames = 0              # whole frames returned
        self.discarded_bytes = 0     # bytes dropped while searching for SYNC
        self.crc_errors = 0          # candidates whose CHK did not match

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a frame."""
        return len(self._buf)

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.discarded_bytes += n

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
            b1 = buf[1]
            size = (buf[2] << 8) | buf[3]
            if (b1 & 0x80 or (b1 >> 4) > FrameType.CFG3 or (b1 & 0x0F) not in SUPPORTED_VERSIONS
                    or not MIN_FRAME_SIZE <= size <= self.max_frame_size):
                self._drop(1)
                continue
            if len(buf) < size:
                break
            chk = (buf[size - 2] << 8) | buf[size - 1]
            if crc_ccitt(memoryview(buf)[:size - CHK_SIZE]) != chk:
                self.crc_errors += 1
                self._drop(1)
                continue
            out.append(bytes(buf[:size]))
            del buf[:size]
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
