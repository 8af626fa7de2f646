"""IEEE C37.118.2-2011 codec: field layout, scaling, round trips, malformed input, stream framing."""
from __future__ import annotations

import itertools
import math
import struct

import pytest

from tcsc_control.c37118 import (AnalogChannel, Command, CommandFrame, ConfigFrame, DataError,
                                 DataFormat, DataFrame, DigitalWord, FrameError, FrameReader,
                                 FrameType, HeaderFrame, PhasorChannel, PhasorKind, PmuConfig,
                                 PmuData, PolarPhasor, Reason, RectangularPhasor, Stat,
                                 StreamDecoder, Timestamp, crc_ccitt, decode, encode,
                                 encode_command, encode_config, encode_data, encode_header_frame)
from tcsc_control.c37118.examples import (EXAMPLE_SOC, example_config, example_data,
                                          example_pdc_config)

ALL_FORMATS = [DataFormat(*bits) for bits in itertools.product((False, True), repeat=4)]


def crc_reference(data: bytes) -> int:
    """Bit-by-bit CRC-CCITT as the standard's annex describes it (poly 0x1021, init 0xFFFF)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def refresh_crc(frame: bytes) -> bytes:
    return frame[:-2] + struct.pack('>H', crc_ccitt(frame[:-2]))


# ---------------------------------------------------------------------------------------------
# CRC and common header


def test_crc_is_ccitt_false():
    assert crc_ccitt(b'123456789') == 0x29B1
    for data in (b'', b'\x00', b'\xaa\x31\x00\x10', bytes(range(256)) * 3):
        assert crc_ccitt(data) == crc_reference(data)


def test_common_header_layout():
    t = Timestamp(EXAMPLE_SOC, 123456, leap_second_delete=True, leap_second_occurred=False,
                  leap_second_pending=True, time_quality=0xA)
    b = encode_command(CommandFrame(idcode=4321, time=t, command=Command.SEND_CFG2))
    sync, size, idcode, soc, fracsec, cmd, chk = struct.unpack('>HHHIIHH', b)
    assert sync == 0xAA42                              # AA, type 4 (command), version 2 (2011)
    assert size == len(b) == 18
    assert (idcode, soc, cmd) == (4321, EXAMPLE_SOC, 5)
    assert fracsec >> 31 == 0                          # reserved
    assert (fracsec >> 30) & 1 == 1 and (fracsec >> 29) & 1 == 0 and (fracsec >> 28) & 1 == 1
    assert (fracsec >> 24) & 0xF == 0xA and fracsec & 0xFFFFFF == 123456
    assert chk == crc_reference(b[:-2])
    assert decode(b) == CommandFrame(idcode=4321, time=t, command=5)


@pytest.mark.parametrize('ftype,frame', [
    (0x31, example_config()),
    (0x11, HeaderFrame(7, Timestamp(1, 2), 'PMU at bus 3')),
])
def test_sync_frame_type_and_version_2005(ftype, frame):
    frame = type(frame)(**{**frame.__dict__, 'version': 1})
    b = encode(frame)
    assert b[0] == 0xAA and b[1] == ftype
    assert decode(b) == frame


def test_timestamp_seconds():
    t = Timestamp.from_seconds(EXAMPLE_SOC + 0.25, 1_000_000)
    assert (t.soc, t.fracsec) == (EXAMPLE_SOC, 250_000)
    assert t.seconds(1_000_000) == EXAMPLE_SOC + 0.25
    t = Timestamp.from_seconds(EXAMPLE_SOC + 0.9999999, 1000)   # rounds up into the next second
    assert (t.soc, t.fracsec) == (EXAMPLE_SOC + 1, 0)


# ---------------------------------------------------------------------------------------------
# configuration


def test_config_layout_field_by_field():
    cfg = example_config(idcode=7, data_rate=-5)
    b = encode_config(cfg)
    assert b[1] == 0x32 and struct.unpack_from('>H', b, 2)[0] == len(b) == cfg.frame_size
    time_base, num_pmu = struct.unpack_from('>IH', b, 14)
    assert (time_base, num_pmu) == (1_000_000, 1)
    assert b[20:36] == b'BUS 3 PMU       '
    idcode, fmt, phnmr, annmr, dgnmr = struct.unpack_from('>HHHHH', b, 36)
    assert (idcode, fmt, phnmr, annmr, dgnmr) == (7, 0b0001, 4, 1, 1)
    names = [b[46 + 16 * i:62 + 16 * i] for i in range(4 + 1 + 16)]
    assert names[0] == b'VA              ' and names[3] == b'I LINE 1        '
    assert names[4] == b'P LINE 1        ' and names[5] == b'BRK00           '
    off = 46 + 16 * 21
    phunits = struct.unpack_from('>4I', b, off)
    assert [u >> 24 for u in phunits] == [0, 0, 0, 1]           # voltage, voltage, voltage, current
    assert phunits[0] & 0xFFFFFF == cfg.pmus[0].phasors[0].scale
    anunit, digunit, fnom, cfgcnt, rate = struct.unpack_from('>IIHHh', b, off + 16)
    assert anunit == (1 << 24) | 1000                          # RMS, scale 1000
    assert digunit == (0x0003 << 16) | 0xFFF0                  # normal status, valid mask
    assert (fnom, cfgcnt, rate) == (0, 1, -5)                  # 60 Hz, count, 5 s per frame
    assert cfg.rate_hz == pytest.approx(0.2)


def test_config_round_trip_pdc_and_cfg1():
    cfg = example_pdc_config()
    b = encode_config(cfg)
    assert decode(b) == cfg and encode(decode(b)) == b
    assert [p.nominal_frequency for p in decode(b).pmus] == [60, 50, 60]
    cfg1 = ConfigFrame(**{**cfg.__dict__, 'frame_type': FrameType.CFG1})
    b1 = encode_config(cfg1)
    assert b1[1] == 0x22 and decode(b1) == cfg1


def test_negative_anunit_and_user_defined_kind():
    cfg = example_config()
    p = cfg.pmus[0]
    p2 = PmuConfig(**{**p.__dict__, 'analogs': (AnalogChannel('X', 200, -12345),)})
    cfg2 = ConfigFrame(**{**cfg.__dict__, 'pmus': (p2,)})
    b = encode_config(cfg2)
    assert decode(b).pmus[0].analogs == (AnalogChannel('X', 200, -12345),)


def test_invalid_config_values_refused_at_construction():
    p = example_config().pmus[0]
    with pytest.raises(ValueError, match='FNOM'):
        PmuConfig(**{**p.__dict__, 'nominal_frequency': 55})
    with pytest.raises(ValueError, match='longer than 16'):
        PmuConfig(**{**p.__dict__, 'station_name': 'X' * 17})
    with pytest.raises(ValueError, match='DATA_RATE'):
        ConfigFrame(idcode=1, time=Timestamp(0), time_base=10, pmus=(p,), data_rate=0)
    with pytest.raises(ValueError, match='IDCODE'):
        ConfigFrame(idcode=0, time=Timestamp(0), time_base=10, pmus=(p,), data_rate=1)
    with pytest.raises(ValueError, match='PHUNIT scale 0'):
        PmuConfig('S', 1, phasors=(PhasorChannel('V', scale=0),))
    PmuConfig('S', 1, phasors=(PhasorChannel('V', scale=0),), format=DataFormat(phasor_float=True))


# ---------------------------------------------------------------------------------------------
# data frames


@pytest.mark.parametrize('fmt', ALL_FORMATS, ids=lambda f: f'fmt{f.word:x}')
def test_data_round_trip_every_format(fmt):
    cfg = example_config(fmt=fmt)
    for k in range(5):
        d = example_data(cfg, k)
        b = encode_data(d, cfg)
        assert len(b) == cfg.data_frame_size
        back = decode(b, cfg)
        assert encode_data(back, cfg) == b
        for got, want in zip(back.pmus[0].phasors, d.pmus[0].phasors):
            assert type(got) is (PolarPhasor if fmt.polar else RectangularPhasor)
            tol = 1e-6 * abs(want.value) if fmt.phasor_float else 2 * cfg.pmus[0].phasors[0].unit_per_bit
            assert abs(got.value - want.value) <= tol
        assert back.pmus[0].frequency == pytest.approx(d.pmus[0].frequency, abs=1e-5)
        assert back.pmus[0].rocof == pytest.approx(d.pmus[0].rocof, abs=1e-6)
        assert back.pmus[0].digitals == d.pmus[0].digitals


def test_integer_phasor_scaling_freq_and_dfreq():
    ch = PhasorChannel('VA', PhasorKind.VOLTAGE, 915527)     # 9.15527 V per bit
    p = PmuConfig('S', 3, phasors=(ch, PhasorChannel('IA', PhasorKind.CURRENT, 4578)),
                  analogs=(AnalogChannel('A'),), digitals=(), format=DataFormat(polar=True),
                  nominal_frequency=50)
    cfg = ConfigFrame(idcode=3, time=Timestamp(10), time_base=1000, pmus=(p,), data_rate=50)
    d = DataFrame(3, Timestamp(10, 20), (PmuData(
        phasors=(PolarPhasor(14635 * 9.15527, 0.5), PolarPhasor(100 * 0.04578, -3.1416)),
        frequency=49.985, rocof=1.23, analogs=(-7,)),))
    b = encode_data(d, cfg)
    stat, m1, a1, m2, a2, freq, dfreq, an = struct.unpack_from('>HHhHhhhh', b, 14)
    assert (stat, m1, a1, m2, a2) == (0, 14635, 5000, 100, -31416)
    assert (freq, dfreq, an) == (-15, 123, -7)                 # mHz from 50 Hz; Hz/s x 100
    back = decode(b, cfg).pmus[0]
    assert back.phasors[0].magnitude == pytest.approx(14635 * 9.15527)
    assert back.frequency == pytest.approx(49.985) and back.rocof == pytest.approx(1.23)


def test_rectangular_float_layout():
    p = PmuConfig('S', 3, phasors=(PhasorChannel('VA'),),
                  format=DataFormat(polar=False, phasor_float=True, freq_float=True))
    cfg = ConfigFrame(idcode=3, time=Timestamp(10), time_base=1000, pmus=(p,), data_rate=50)
    b = encode_data(DataFrame(3, Timestamp(10), (PmuData(phasors=(complex(3.0, -4.0),),
                                                          frequency=59.5, rocof=-0.5),)), cfg)
    assert struct.unpack_from('>Hffff', b, 14) == (0, 3.0, -4.0, 59.5, -0.5)


def test_stat_bits():
    for bit, kw in [(15, dict(data_error=DataError.TEST_MODE)), (14, dict(data_error=1)),
                    (13, dict(sync_lost=True)), (12, dict(sorted_by_arrival=True)),
                    (11, dict(trigger=True)), (10, dict(config_change=True)),
                    (9, dict(data_modified=True)), (6, dict(time_quality=1)),
                    (8, dict(time_quality=4)), (4, dict(unlocked_time=1)),
                    (5, dict(unlocked_time=2)), (0, dict(trigger_reason=1)),
                    (3, dict(trigger_reason=8))]:
        s = Stat(**kw)
        assert s.word == 1 << bit, kw
        assert Stat.from_word(s.word) == s
    cfg = example_config()
    s = Stat(data_error=3, sync_lost=True, time_quality=7, unlocked_time=3, trigger_reason=15)
    b = encode_data(example_data(cfg, 0, stat=s), cfg)
    assert struct.unpack_from('>H', b, 14)[0] == 0xE000 | 0x1C0 | 0x30 | 0xF
    assert decode(b, cfg).pmus[0].stat == s


def test_pdc_data_blocks_in_order():
    cfg = example_pdc_config()
    d = example_data(cfg, 3)
    b = encode_data(d, cfg)
    back = decode(b, cfg)
    assert len(back.pmus) == 3 and encode_data(back, cfg) == b
    assert back.pmus[1].frequency == pytest.approx(50.009, abs=1e-5)   # float, FNOM 50


def test_data_encode_checks_against_config():
    cfg = example_config()
    d = example_data(cfg)
    with pytest.raises(ValueError, match='IDCODE'):
        encode_data(DataFrame(8, d.time, d.pmus), cfg)
    with pytest.raises(ValueError, match='PMU blocks'):
        encode_data(DataFrame(7, d.time, d.pmus * 2), cfg)
    big = PmuData(**{**d.pmus[0].__dict__, 'frequency': 100.0})
    with pytest.raises(ValueError, match='FREQ'):
        encode_data(DataFrame(7, d.time, (big,)), cfg)
    with pytest.raises(ValueError, match='data frame needs its configuration'):
        encode(d)


# ---------------------------------------------------------------------------------------------
# header and command


def test_header_and_command_round_trip():
    t = Timestamp(EXAMPLE_SOC, 5)
    h = HeaderFrame(9, t, 'TCSC WAC test PMU, 4 phasors')
    assert decode(encode(h)) == h and decode(encode(h)).text.startswith('TCSC')
    for cmd in Command:
        c = CommandFrame(9, t, cmd, b'\x00\x01\x02\x03' if cmd == Command.EXTENDED else b'')
        assert decode(encode(c)) == c
    with pytest.raises(ValueError, match='16-bit words'):
        CommandFrame(9, t, Command.EXTENDED, b'\x01')


# ---------------------------------------------------------------------------------------------
# malformed input: specific reasons


def reason(buf: bytes, config=None, **kw) -> str:
    with pytest.raises(FrameError) as e:
        decode(buf, config, **kw)
    return e.value.reason


def test_malformed_common_fields():
    good = encode(CommandFrame(9, Timestamp(1), Command.TURN_ON))
    assert reason(b'') == Reason.TRUNCATED
    assert reason(b'\xab' + good[1:]) == Reason.BAD_SYNC
    assert reason(good[:1] + b'\xc2' + good[2:]) == Reason.BAD_SYNC          # reserved bit 7
    assert reason(good[:1] + b'\x62' + good[2:]) == Reason.UNKNOWN_FRAME_TYPE
    assert reason(good[:1] + b'\x4f' + good[2:]) == Reason.UNSUPPORTED_VERSION
    assert reason(good[:3]) == Reason.TRUNCATED
    assert reason(good[:2] + b'\x00\x0f' + good[4:]) == Reason.FRAMESIZE_TOO_SMALL
    assert reason(good[:2] + b'\xff\xff' + good[4:]) == Reason.TRUNCATED
    assert reason(good[:-1]) == Reason.TRUNCATED
    assert reason(good + b'\x00') == Reason.TRAILING_BYTES
    big = encode(HeaderFrame(9, Timestamp(1), 'x' * 200))
    assert reason(big, max_frame_size=128) == Reason.FRAMESIZE_TOO_LARGE
    with pytest.raises(FrameError, match=r'CHK 0x[0-9a-f]{4} in frame, computed 0x[0-9a-f]{4}'):
        decode(good[:-1] + bytes([good[-1] ^ 1]))
    assert reason(refresh_crc(good[:4] + b'\x00\x00' + good[6:])) == Reason.BAD_FIELD   # IDCODE 0
    assert reason(refresh_crc(good[:10] + b'\x80' + good[11:])) == Reason.BAD_FIELD     # bit 31
    cfg3 = refresh_crc(good[:1] + b'\x52' + good[2:])
    assert reason(cfg3) == Reason.UNSUPPORTED


def _patched_config(offset: int, value: bytes) -> bytes:
    b = bytearray(encode_config(example_config()))
    b[offset:offset + len(value)] = value
    return refresh_crc(bytes(b))


def test_malformed_config_sizes():
    # NUM_PMU at 18, PHNMR at 40, ANNMR at 42, DGNMR at 44, FORMAT at 38, TIME_BASE at 14
    for off in (18, 40, 42, 44):
        with pytest.raises(FrameError) as e:
            decode(_patched_config(off, b'\xff\xff'))
        assert e.value.reason == Reason.BAD_CONFIG and 'need' in e.value.detail
    assert reason(_patched_config(18, b'\x00\x00')) == Reason.BAD_CONFIG     # NUM_PMU 0
    assert reason(_patched_config(40, b'\x00\x03')) in (Reason.SIZE_MISMATCH, Reason.BAD_FIELD)
    assert reason(_patched_config(14, b'\x00\x00\x00\x00')) == Reason.BAD_CONFIG   # TIME_BASE 0
    assert reason(_patched_config(14, b'\x01')) == Reason.BAD_FIELD          # reserved byte
    assert reason(_patched_config(38, b'\x00\x10')) == Reason.BAD_FIELD      # FORMAT bit 4
    b = encode_config(example_config())
    assert reason(refresh_crc(b[:-4] + b'\x00\x00' + b[-2:])) == Reason.BAD_CONFIG   # DATA_RATE 0
    assert reason(refresh_crc(b[:-8] + b'\x00\x02' + b[-6:])) == Reason.BAD_FIELD    # FNOM bit 1
    assert reason(_patched_config(20, b'\xe9')) == Reason.BAD_FIELD          # non-ASCII STN
    # a frame cut short but with FRAMESIZE and CRC made consistent
    short = b[:100] + b'\x00\x00'
    short = refresh_crc(short[:2] + struct.pack('>H', len(short)) + short[4:])
    assert reason(short) in (Reason.BAD_CONFIG, Reason.SIZE_MISMATCH)


def test_malformed_data_frames():
    cfg = example_config()
    b = encode_data(example_data(cfg, 1), cfg)
    assert reason(b) == Reason.CONFIG_REQUIRED
    assert reason(b, example_config(idcode=8)) == Reason.CONFIG_MISMATCH
    other = example_config(fmt=DataFormat(phasor_float=True))
    with pytest.raises(FrameError) as e:
        decode(b, other)
    assert e.value.reason == Reason.SIZE_MISMATCH and str(other.data_frame_size) in e.value.detail
    late = refresh_crc(b[:11] + struct.pack('>I', 1_000_000)[1:] + b[14:])
    assert reason(late, cfg) == Reason.BAD_FIELD                           # FRACSEC >= TIME_BASE
    fcfg = example_config(fmt=DataFormat(freq_float=True))
    fb = bytearray(encode_data(example_data(fcfg), fcfg))
    off = 14 + 2 + 4 * 4
    fb[off:off + 4] = b'\x7f\x80\x00\x01'                                  # signalling NaN FREQ
    assert reason(refresh_crc(bytes(fb)), fcfg) == Reason.BAD_FIELD
    fb[off:off + 4] = b'\x7f\xc0\x00\x00'                                  # quiet NaN: accepted
    nan = decode(refresh_crc(bytes(fb)), fcfg)
    assert math.isnan(nan.pmus[0].frequency)
    assert encode_data(nan, fcfg) == refresh_crc(bytes(fb))


# ---------------------------------------------------------------------------------------------
# stream framing


def _stream() -> tuple[ConfigFrame, list[bytes]]:
    cfg = example_pdc_config()
    t = Timestamp(EXAMPLE_SOC)
    frames = [encode(CommandFrame(cfg.idcode, t, Command.SEND_CFG2)), encode_config(cfg),
              encode_header_frame(HeaderFrame(cfg.idcode, t, 'PDC'))]
    frames += [encode_data(example_data(cfg, k), cfg) for k in range(4)]
    return cfg, frames


def test_reader_any_chunking():
    _, frames = _stream()
    stream = b''.join(frames)
    for size in (1, 2, 3, 7, 64, 1000, len(stream)):
        r = FrameReader()
        out = []
        for i in range(0, len(stream), size):
            out += r.feed(stream[i:i + size])
        assert out == frames and r.pending == 0 and r.discarded_bytes == 0


def test_reader_resyncs_after_garbage_and_bad_crc():
    _, frames = _stream()
    corrupt = bytearray(frames[4])
    corrupt[20] ^= 0xFF
    garbage = b'\x00\xaa\xaa\x01\xaa\x31\x00\x05' + b'\xaa\x01\x00\x20' + bytes(30)
    stream = garbage + frames[0] + bytes(corrupt) + frames[5] + b'\xaa\x02' + frames[6]
    r = FrameReader()
    out = [f for i in range(0, len(stream), 5) for f in r.feed(stream[i:i + 5])]
    assert out == [frames[0], frames[5], frames[6]]
    assert r.crc_errors >= 1 and r.discarded_bytes > len(garbage)
    assert r.false_syncs >= 2          # 0xaa01aa31 and 0xaa02aa02 claim ~43 kB frames


def test_reader_buffer_is_bounded():
    r = FrameReader(max_frame_size=256)
    r.feed(b'\xaa\x31\xff\xff' + bytes(10_000))     # FRAMESIZE above the cap: not waited for
    assert r.pending < 4
    r.feed(b'\xaa\x31\x01\x00')                     # plausible 256-byte candidate
    r.feed(bytes(1000))                             # ... whose CRC fails: dropped, rescanned
    assert r.pending < 256 and r.crc_errors == 1
    with pytest.raises(ValueError):
        FrameReader(max_frame_size=70_000)


def test_stream_decoder_tracks_config_and_collects_errors():
    cfg, frames = _stream()
    data_before_cfg = frames[3]
    dec = StreamDecoder()
    out = dec.feed(data_before_cfg + b''.join(frames))
    assert dec.error_count == 1 and dec.errors[0].reason == Reason.CONFIG_REQUIRED
    assert [type(f).__name__ for f in out] == (['CommandFrame', 'ConfigFrame', 'HeaderFrame']
                                               + ['DataFrame'] * 4)
    assert dec.configs[cfg.idcode] == cfg
    assert out[-1] == decode(frames[-1], cfg)


def test_digital_word_needs_16_names():
    with pytest.raises(ValueError, match='16 channel names'):
        DigitalWord(('a',) * 15)
