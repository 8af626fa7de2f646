"""Property tests of the C37.118.2 decoder: only FrameError for bad bytes, and a byte-level oracle
(whatever it accepts re-encodes to the same bytes).  Needs ``hypothesis`` (skipped without it)."""
from __future__ import annotations

import os
import struct

import pytest

hypothesis = pytest.importorskip('hypothesis')
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tcsc_control.c37118 import (AnalogChannel, CommandFrame, ConfigFrame, DataFormat,  # noqa: E402
                                 DigitalWord, FrameError, FrameReader, FrameType, HeaderFrame,
                                 PhasorChannel, PmuConfig, Timestamp, crc_ccitt, decode, encode,
                                 encode_data)
from tcsc_control.c37118.examples import example_data  # noqa: E402

FUZZ = settings(max_examples=int(os.environ.get('TCSC_WAC_FUZZ_EXAMPLES', '300')), deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

names = st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E), max_size=16)
idcodes = st.integers(1, 0xFFFE)
formats = st.builds(DataFormat, st.booleans(), st.booleans(), st.booleans(), st.booleans())


@st.composite
def timestamps(draw, time_base=0xFFFFFF):
    return Timestamp(draw(st.integers(0, 0xFFFFFFFF)), draw(st.integers(0, time_base - 1)),
                     draw(st.booleans()), draw(st.booleans()), draw(st.booleans()),
                     draw(st.integers(0, 15)))


@st.composite
def pmu_configs(draw):
    fmt = draw(formats)
    lo = 0 if fmt.phasor_float else 1
    phasors = draw(st.lists(st.builds(PhasorChannel, names, st.integers(0, 1),
                                      st.integers(lo, 0xFFFFFF)), max_size=4))
    analogs = draw(st.lists(st.builds(AnalogChannel, names, st.integers(0, 255),
                                      st.integers(-0x800000, 0x7FFFFF)), max_size=2))
    digitals = draw(st.lists(st.builds(DigitalWord, st.tuples(*[names] * 16),
                                       st.integers(0, 0xFFFF), st.integers(0, 0xFFFF)),
                             max_size=1))
    return PmuConfig(draw(names), draw(idcodes), tuple(phasors), tuple(analogs), tuple(digitals),
                     fmt, draw(st.sampled_from([50, 60])), draw(st.integers(0, 0xFFFF)))


@st.composite
def configs(draw):
    time_base = draw(st.integers(1, 0xFFFFFF))
    rate = draw(st.integers(-32767, 32767).filter(bool))
    return ConfigFrame(draw(idcodes), draw(timestamps(time_base)), time_base,
                       tuple(draw(st.lists(pmu_configs(), min_size=1, max_size=3))), rate,
                       draw(st.sampled_from([FrameType.CFG1, FrameType.CFG2])),
                       draw(st.sampled_from([1, 2])))


def raw_data_frame(cfg: ConfigFrame, body: bytes, fracsec: int, version: int = 2) -> bytes:
    head = struct.pack('>BBHHII', 0xAA, version, 16 + len(body), cfg.idcode, 0, fracsec)
    msg = head + body
    return msg + struct.pack('>H', crc_ccitt(msg))


def assert_decodes_or_frame_error(buf: bytes, config=None):
    """The decoder's contract on arbitrary bytes."""
    try:
        frame = decode(buf, config)
    except FrameError:
        return None
    assert encode(frame, config) == buf            # byte-level oracle
    return frame


@FUZZ
@given(cfg=configs())
def test_config_round_trip(cfg):
    b = encode(cfg)
    assert len(b) == cfg.frame_size
    assert decode(b) == cfg
    assert encode(decode(b)) == b


@FUZZ
@given(cfg=configs(), data=st.data())
def test_any_data_body_decodes_or_frame_error(cfg, data):
    """Every bit pattern of the configured size: accepted frames re-encode identically."""
    body = data.draw(st.binary(min_size=cfg.data_frame_size - 16,
                               max_size=cfg.data_frame_size - 16))
    frac = data.draw(st.integers(0, cfg.time_base - 1))
    assert_decodes_or_frame_error(raw_data_frame(cfg, body, frac), cfg)


@FUZZ
@given(buf=st.binary(max_size=300))
def test_random_bytes_only_frame_error(buf):
    assert_decodes_or_frame_error(buf)


@FUZZ
@given(buf=st.binary(min_size=12, max_size=300), data=st.data())
def test_random_bodies_with_valid_prefix_and_crc(buf, data):
    """SYNC, FRAMESIZE and CHK made right so the body parsers see the garbage."""
    ftype = data.draw(st.integers(0, 5))
    b = bytes([0xAA, (ftype << 4) | data.draw(st.sampled_from([1, 2]))])
    b += struct.pack('>H', len(buf) + 6) + buf
    b += struct.pack('>H', crc_ccitt(b))
    assert_decodes_or_frame_error(b, data.draw(st.one_of(st.none(), configs())))


def _valid_frames(cfg: ConfigFrame) -> list[bytes]:
    t = Timestamp(cfg.time.soc, 0)
    out = [encode(cfg), encode(HeaderFrame(cfg.idcode, t, 'header text')),
           encode(CommandFrame(cfg.idcode, t, 8, b'\x12\x34'))]
    if cfg.frame_type == FrameType.CFG2 and cfg.data_rate > 0:
        try:
            out.append(encode_data(example_data(cfg, 1), cfg))
        except ValueError:
            pass        # random scales can push the example values out of 16-bit range
    return out


@FUZZ
@given(cfg=configs(), data=st.data())
def test_single_byte_mutations(cfg, data):
    frames = _valid_frames(cfg)
    b = bytearray(data.draw(st.sampled_from(frames)))
    pos = data.draw(st.integers(0, len(b) - 1))
    b[pos] = data.draw(st.integers(0, 255))
    mutated = bytes(b)
    assert_decodes_or_frame_error(mutated, cfg)
    if data.draw(st.booleans()):     # and with CHK fixed up, to reach the field checks
        fixed = mutated[:-2] + struct.pack('>H', crc_ccitt(mutated[:-2]))
        assert_decodes_or_frame_error(fixed, cfg)


@FUZZ
@given(cfg=configs(), data=st.data())
def test_resized_frames(cfg, data):
    """Cut or extended bodies with FRAMESIZE and CHK consistent: the size checks must hold."""
    b = data.draw(st.sampled_from(_valid_frames(cfg)))
    body = b[14:-2]
    n = data.draw(st.integers(0, len(body) + 8))
    body = (body + data.draw(st.binary(min_size=8, max_size=8)))[:n]
    msg = b[:2] + struct.pack('>H', 16 + n) + b[4:14] + body
    assert_decodes_or_frame_error(msg + struct.pack('>H', crc_ccitt(msg)), cfg)


@FUZZ
@given(cfg=configs(), data=st.data())
def test_reader_recovers_frames_between_garbage(cfg, data):
    frames = _valid_frames(cfg) * 2
    stream = b''
    for f in frames:
        stream += data.draw(st.binary(max_size=40)) + f
    stream += data.draw(st.binary(max_size=40))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=20)))
    r = FrameReader()
    out = []
    prev = 0
    for c in cuts + [len(stream)]:
        out += r.feed(stream[prev:c])
        prev = c
    assert out == frames
