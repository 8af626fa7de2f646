"""IEEE C37.118.2-2011 synchrophasor frames: immutable dataclasses, an encoder and a decoder.

Every frame starts with the common fields SYNC (2 bytes: 0xAA, then frame type in bits 6-4 and the
version in bits 3-0), FRAMESIZE (2), IDCODE (2), SOC (4) and FRACSEC (4: time-quality flags in
bits 31-24, the fraction of second in bits 23-0), and ends with CHK (2, CRC-CCITT).  In between:

* data frame:      per PMU block STAT, PHASORS, FREQ, DFREQ, ANALOG, DIGITAL (layout from CFG-2);
* header frame:    free ASCII text;
* CFG-1 / CFG-2:   TIME_BASE, NUM_PMU, per PMU block STN, IDCODE, FORMAT, PHNMR, ANNMR, DGNMR,
                   CHNAM, PHUNIT, ANUNIT, DIGUNIT, FNOM, CFGCNT; then DATA_RATE;
* command frame:   CMD and optional EXTFRAME (16-bit words).

CFG-3 (frame type 5) is recognised and refused (``FrameError`` with reason ``unsupported``).

The decoder never lets an ``IndexError``/``struct.error`` out: any malformed input raises
:class:`FrameError`, whose ``reason`` is one of the :class:`Reason` constants.  It is strict in one
more way: reserved bits (SYNC bit 7, FRACSEC bit 31, TIME_BASE bits 31-24, FORMAT bits 15-4, FNOM
bits 15-1, PHUNIT type above 1) must be zero, so that everything it accepts re-encodes to the very
same bytes (``encode(decode(b, cfg), cfg) == b``).

Engineering units: phasors in volts or amperes and radians (16-bit integers scaled by PHUNIT x
10^-5 V or A per bit, angles by 10^-4 rad per bit), FREQ as the absolute frequency in Hz (the
integer form carries the deviation from FNOM in mHz), DFREQ in Hz/s (integer form x 100).  Analog
values are kept as sent (16-bit signed integer or float): their scaling (ANUNIT) is user defined.
"""
from __future__ import annotations

import cmath
import math
import struct
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Optional, Union

from tcsc_control.c37118.crc import crc_ccitt

SYNC_BYTE = 0xAA
VERSION_2005 = 1
VERSION_2011 = 2
SUPPORTED_VERSIONS = (VERSION_2005, VERSION_2011)
COMMON_HEADER_SIZE = 14          # SYNC + FRAMESIZE + IDCODE + SOC + FRACSEC
CHK_SIZE = 2
MIN_FRAME_SIZE = COMMON_HEADER_SIZE + CHK_SIZE
MAX_FRAME_SIZE = 0xFFFF          # FRAMESIZE is a 16-bit word
NAME_SIZE = 16                   # STN and CHNAM in CFG-1/CFG-2
MAX_FRACSEC = 0xFFFFFF
MAX_TIME_BASE = 0xFFFFFF
MAX_EXTFRAME = MAX_FRAME_SIZE - MIN_FRAME_SIZE - 2   # 65 517, even: 65 516
_PMU_FIXED_SIZE = NAME_SIZE + 5 * 2 + 2 + 2          # STN..DGNMR, FNOM, CFGCNT (no channels)


class FrameType(IntEnum):
    """SYNC bits 6-4."""
    DATA = 0
    HEADER = 1
    CFG1 = 2
    CFG2 = 3
    COMMAND = 4
    CFG3 = 5


class Command(IntEnum):
    """CMD word of a command frame (other values are reserved or user designated; kept as int)."""
    TURN_OFF = 0x0001          # turn off transmission of data frames
    TURN_ON = 0x0002           # turn on transmission of data frames
    SEND_HEADER = 0x0003
    SEND_CFG1 = 0x0004
    SEND_CFG2 = 0x0005
    SEND_CFG3 = 0x0006
    EXTENDED = 0x0008          # extended frame


class MessageTimeQuality(IntEnum):
    """FRACSEC bits 27-24: worst-case clock accuracy of the message time stamp."""
    LOCKED = 0x0               # normal operation, clock locked to UTC-traceable source
    WITHIN_1NS = 0x1
    WITHIN_10NS = 0x2
    WITHIN_100NS = 0x3
    WITHIN_1US = 0x4
    WITHIN_10US = 0x5
    WITHIN_100US = 0x6
    WITHIN_1MS = 0x7
    WITHIN_10MS = 0x8
    WITHIN_100MS = 0x9
    WITHIN_1S = 0xA
    WITHIN_10S = 0xB
    FAULT = 0xF                # clock failure, time not reliable


class DataError(IntEnum):
    """STAT bits 15-14."""
    GOOD = 0                   # good measurement data, no errors
    PMU_ERROR = 1              # PMU error, no information about data
    TEST_MODE = 2              # PMU in test mode or absent data tags inserted (do not use values)
    PMU_ERROR_DO_NOT_USE = 3   # PMU error (do not use values)


class PmuTimeQuality(IntEnum):
    """STAT bits 8-6: estimated maximum time error."""
    NOT_USED = 0               # code from a previous version of the profile
    UNDER_100NS = 1
    UNDER_1US = 2
    UNDER_10US = 3
    UNDER_100US = 4
    UNDER_1MS = 5
    UNDER_10MS = 6
    OVER_10MS_OR_UNKNOWN = 7


class UnlockedTime(IntEnum):
    """STAT bits 5-4."""
    LOCKED_OR_UNDER_10S = 0
    UNDER_100S = 1
    UNDER_1000S = 2
    OVER_1000S = 3


class TriggerReason(IntEnum):
    """STAT bits 3-0 (8-15: user defined)."""
    MANUAL = 0
    MAGNITUDE_LOW = 1
    MAGNITUDE_HIGH = 2
    PHASE_ANGLE_DIFF = 3
    FREQUENCY_HIGH_OR_LOW = 4
    DF_DT_HIGH = 5
    RESERVED = 6
    DIGITAL = 7


class PhasorKind(IntEnum):
    """PHUNIT most significant byte."""
    VOLTAGE = 0
    CURRENT = 1


class AnalogKind(IntEnum):
    """ANUNIT most significant byte (5-64 reserved, 65-255 user defined; kept as int)."""
    POINT_ON_WAVE = 0
    RMS = 1
    PEAK = 2


class Reason:
    """The ``reason`` of a :class:`FrameError`."""
    BAD_SYNC = 'bad_sync'
    UNKNOWN_FRAME_TYPE = 'unknown_frame_type'
    UNSUPPORTED = 'unsupported'
    UNSUPPORTED_VERSION = 'unsupported_version'
    FRAMESIZE_TOO_SMALL = 'framesize_too_small'
    FRAMESIZE_TOO_LARGE = 'framesize_too_large'
    TRUNCATED = 'truncated'
    TRAILING_BYTES = 'trailing_bytes'
    CRC_MISMATCH = 'crc_mismatch'
    BAD_CONFIG = 'bad_config'
    BAD_FIELD = 'bad_field'
    SIZE_MISMATCH = 'size_mismatch'
    CONFIG_REQUIRED = 'config_required'
    CONFIG_MISMATCH = 'config_mismatch'


class FrameError(ValueError):
    """A byte string that is not a valid C37.118.2 frame; ``reason`` says which rule it broke."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f'{reason}: {detail}')
        self.reason = reason
        self.detail = detail


# ----------------------------------------------------------------------------------------------
# value checks shared by the dataclasses (ValueError on construction) and the decoder


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{name} must be an int, got {value!r}')
    if not lo <= value <= hi:
        raise ValueError(f'{name}={value} is outside [{lo}, {hi}]')


def _check_idcode(name: str, value: object) -> None:
    # 1..65534: 0 and 65535 are reserved by the standard
    _check_int(name, value, 1, 0xFFFE)


def _check_name(name: str, value: object) -> None:
    if not isinstance(value, str):
        raise ValueError(f'{name} must be a str, got {value!r}')
    if len(value) > NAME_SIZE:
        raise ValueError(f'{name} {value!r} is longer than {NAME_SIZE} characters')
    if not value.isascii():
        raise ValueError(f'{name} {value!r} is not ASCII')


def _check_version(value: object) -> None:
    if value not in SUPPORTED_VERSIONS:
        raise ValueError(f'version {value!r} is not one of {SUPPORTED_VERSIONS}')


def _as_tuple(obj: object, attr: str) -> None:
    value = getattr(obj, attr)
    if not isinstance(value, tuple):
        object.__setattr__(obj, attr, tuple(value))


# ----------------------------------------------------------------------------------------------
# common fields


@dataclass(frozen=True)
class Timestamp:
    """SOC and FRACSEC: second of century (UNIX time, UTC), fraction count and time quality flags.

    The fraction of second is ``fracsec / TIME_BASE`` (TIME_BASE from the configuration).
    """
    soc: int
    fracsec: int = 0
    leap_second_delete: bool = False      # FRACSEC bit 30: leap second direction, 0 add, 1 delete
    leap_second_occurred: bool = False    # bit 29
    leap_second_pending: bool = False     # bit 28
    time_quality: int = MessageTimeQuality.LOCKED   # bits 27-24

    def __post_init__(self) -> None:
        _check_int('SOC', self.soc, 0, 0xFFFFFFFF)
        _check_int('FRACSEC', self.fracsec, 0, MAX_FRACSEC)
        _check_int('message time quality', self.time_quality, 0, 15)
        for f in ('leap_second_delete', 'leap_second_occurred', 'leap_second_pending'):
            if not isinstance(getattr(self, f), bool):
                raise ValueError(f'{f} must be a bool')

    @property
    def fracsec_word(self) -> int:
        """The 32-bit FRACSEC field (bit 31 reserved, zero)."""
        flags = ((self.leap_second_delete << 6) | (self.leap_second_occurred << 5)
                 | (self.leap_second_pending << 4) | self.time_quality)
        return (flags << 24) | self.fracsec

    @classmethod
    def from_fracsec_word(cls, soc: int, word: int) -> 'Timestamp':
        if word & 0x80000000:
            raise ValueError('FRACSEC bit 31 is reserved and must be 0')
        flags = word >> 24
        return cls(soc=soc, fracsec=word & MAX_FRACSEC, leap_second_delete=bool(flags & 0x40),
                   leap_second_occurred=bool(flags & 0x20), leap_second_pending=bool(flags & 0x10),
                   time_quality=flags & 0x0F)

    def seconds(self, time_base: int) -> float:
        """UNIX time in seconds (``SOC + FRACSEC / TIME_BASE``)."""
        return self.soc + self.fracsec / time_base

    @classmethod
    def from_seconds(cls, t: float, time_base: int, **flags: object) -> 'Timestamp':
        """The time stamp nearest to UNIX time ``t`` at resolution ``1 / time_base``."""
        _check_int('TIME_BASE', time_base, 1, MAX_TIME_BASE)
        soc = math.floor(t)
        frac = round((t - soc) * time_base)
        if frac >= time_base:
            soc, frac = soc + 1, frac - time_base
        return cls(soc=soc, fracsec=frac, **flags)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------
# configuration (CFG-1 / CFG-2)


@dataclass(frozen=True)
class DataFormat:
    """FORMAT word: bit 0 polar (else rectangular), bit 1 float phasors, bit 2 float analogs,
    bit 3 float FREQ/DFREQ (bits 15-4 unused)."""
    polar: bool = True
    phasor_float: bool = False
    analog_float: bool = False
    freq_float: bool = False

    @property
    def word(self) -> int:
        return (self.polar | (self.phasor_float << 1) | (self.analog_float << 2)
                | (self.freq_float << 3))

    @classmethod
    def from_word(cls, word: int) -> 'DataFormat':
        if word & 0xFFF0:
            raise ValueError(f'FORMAT 0x{word:04x}: bits 15-4 are unused and must be 0')
        return cls(polar=bool(word & 1), phasor_float=bool(word & 2), analog_float=bool(word & 4),
                   freq_float=bool(word & 8))

    @property
    def phasor_size(self) -> int:
        return 8 if self.phasor_float else 4

    @property
    def analog_size(self) -> int:
        return 4 if self.analog_float else 2

    @property
    def freq_size(self) -> int:
        return 4 if self.freq_float else 2


@dataclass(frozen=True)
class PhasorChannel:
    """CHNAM and PHUNIT of one phasor.  ``scale`` is the 24-bit PHUNIT value in 10^-5 V (or A)
    per bit of 16-bit integer data; it is ignored (but sent) for floating-point phasors."""
    name: str
    kind: int = PhasorKind.VOLTAGE
    scale: int = 1

    def __post_init__(self) -> None:
        _check_name('phasor channel name', self.name)
        _check_int('PHUNIT type', self.kind, 0, 1)
        _check_int('PHUNIT scale', self.scale, 0, 0xFFFFFF)

    @property
    def unit_per_bit(self) -> float:
        """Volts (or amperes) per bit of integer phasor data."""
        return self.scale * 1e-5

    @property
    def phunit(self) -> int:
        return (self.kind << 24) | self.scale

    @classmethod
    def scale_for(cls, full_scale: float) -> int:
        """The PHUNIT scale that maps +-32767 integer counts onto +-``full_scale`` V or A."""
        return max(1, min(0xFFFFFF, round(full_scale / 32767 / 1e-5)))


@dataclass(frozen=True)
class AnalogChannel:
    """CHNAM and ANUNIT of one analog value: ``kind`` the MSB (0 point-on-wave, 1 RMS, 2 peak,
    65-255 user defined), ``scale`` the signed 24-bit user-defined scaling."""
    name: str
    kind: int = AnalogKind.POINT_ON_WAVE
    scale: int = 1

    def __post_init__(self) -> None:
        _check_name('analog channel name', self.name)
        _check_int('ANUNIT type', self.kind, 0, 255)
        _check_int('ANUNIT scale', self.scale, -0x800000, 0x7FFFFF)

    @property
    def anunit(self) -> int:
        return (self.kind << 24) | (self.scale & 0xFFFFFF)


@dataclass(frozen=True)
class DigitalWord:
    """One 16-bit digital status word: 16 CHNAM (bit 0 first) and DIGUNIT, whose first word is the
    normal status of the inputs (XOR with it gives 0 when normal) and second the valid-input mask."""
    names: tuple[str, ...]
    normal: int = 0x0000
    valid: int = 0xFFFF

    def __post_init__(self) -> None:
        _as_tuple(self, 'names')
        if len(self.names) != 16:
            raise ValueError(f'a digital status word has 16 channel names, got {len(self.names)}')
        for n in self.names:
            _check_name('digital channel name', n)
        _check_int('DIGUNIT normal status mask', self.normal, 0, 0xFFFF)
        _check_int('DIGUNIT valid inputs mask', self.valid, 0, 0xFFFF)

    @property
    def digunit(self) -> int:
        return (self.normal << 16) | self.valid


@dataclass(frozen=True)
class PmuConfig:
    """One PMU block of a configuration frame."""
    station_name: str
    idcode: int
    phasors: tuple[PhasorChannel, ...] = ()
    analogs: tuple[AnalogChannel, ...] = ()
    digitals: tuple[DigitalWord, ...] = ()
    format: DataFormat = DataFormat()
    nominal_frequency: int = 60
    cfgcnt: int = 0

    def __post_init__(self) -> None:
        for attr in ('phasors', 'analogs', 'digitals'):
            _as_tuple(self, attr)
        _check_name('station name', self.station_name)
        _check_idcode('PMU IDCODE', self.idcode)
        for p in self.phasors:
            if not isinstance(p, PhasorChannel):
                raise ValueError(f'phasors must be PhasorChannel, got {p!r}')
            if not self.format.phasor_float and p.scale == 0:
                raise ValueError(f'phasor {p.name!r}: PHUNIT scale 0 with integer phasors')
        if not all(isinstance(a, AnalogChannel) for a in self.analogs):
            raise ValueError('analogs must be AnalogChannel')
        if not all(isinstance(d, DigitalWord) for d in self.digitals):
            raise ValueError('digitals must be DigitalWord')
        if not isinstance(self.format, DataFormat):
            raise ValueError('format must be a DataFormat')
        if self.nominal_frequency not in (50, 60):
            raise ValueError(f'FNOM must be 50 or 60 Hz, got {self.nominal_frequency!r}')
        _check_int('CFGCNT', self.cfgcnt, 0, 0xFFFF)
        for n, what in ((len(self.phasors), 'PHNMR'), (len(self.analogs), 'ANNMR'),
                        (len(self.digitals), 'DGNMR')):
            _check_int(what, n, 0, 0xFFFF)

    @property
    def channel_names(self) -> tuple[str, ...]:
        """CHNAM in wire order: phasors, analogs, then 16 per digital word."""
        return (tuple(p.name for p in self.phasors) + tuple(a.name for a in self.analogs)
                + tuple(n for d in self.digitals for n in d.names))

    @property
    def config_block_size(self) -> int:
        return _pmu_config_size(len(self.phasors), len(self.analogs), len(self.digitals))

    @property
    def data_block_size(self) -> int:
        f = self.format
        return (2 + len(self.phasors) * f.phasor_size + 2 * f.freq_size
                + len(self.analogs) * f.analog_size + 2 * len(self.digitals))


def _pmu_config_size(phnmr: int, annmr: int, dgnmr: int) -> int:
    return _PMU_FIXED_SIZE + NAME_SIZE * (phnmr + annmr + 16 * dgnmr) + 4 * (phnmr + annmr + dgnmr)


@dataclass(frozen=True)
class ConfigFrame:
    """CFG-2 (or CFG-1) frame: the stream's IDCODE, TIME_BASE, PMU blocks and DATA_RATE
    (positive: frames per second; negative: seconds per frame)."""
    idcode: int
    time: Timestamp
    time_base: int
    pmus: tuple[PmuConfig, ...]
    data_rate: int
    frame_type: FrameType = FrameType.CFG2
    version: int = VERSION_2011

    def __post_init__(self) -> None:
        _as_tuple(self, 'pmus')
        _check_idcode('IDCODE', self.idcode)
        if not isinstance(self.time, Timestamp):
            raise ValueError('time must be a Timestamp')
        _check_int('TIME_BASE', self.time_base, 1, MAX_TIME_BASE)
        if self.time.fracsec >= self.time_base:
            raise ValueError(f'FRACSEC {self.time.fracsec} is not below TIME_BASE {self.time_base}')
        if not self.pmus:
            raise ValueError('a configuration needs at least one PMU block (NUM_PMU >= 1)')
        _check_int('NUM_PMU', len(self.pmus), 1, 0xFFFF)
        if not all(isinstance(p, PmuConfig) for p in self.pmus):
            raise ValueError('pmus must be PmuConfig')
        _check_int('DATA_RATE', self.data_rate, -32767, 32767)
        if self.data_rate == 0:
            raise ValueError('DATA_RATE must not be 0')
        if self.frame_type not in (FrameType.CFG1, FrameType.CFG2):
            raise ValueError(f'frame_type must be CFG1 or CFG2, got {self.frame_type!r}')
        object.__setattr__(self, 'frame_type', FrameType(self.frame_type))
        _check_version(self.version)
        if self.frame_size > MAX_FRAME_SIZE:
            raise ValueError(f'configuration frame of {self.frame_size} bytes exceeds FRAMESIZE')
        if self.data_frame_size > MAX_FRAME_SIZE:
            raise ValueError(f'its data frames of {self.data_frame_size} bytes exceed FRAMESIZE')

    @property
    def frame_size(self) -> int:
        return MIN_FRAME_SIZE + 4 + 2 + sum(p.config_block_size for p in self.pmus) + 2

    @property
    def data_frame_size(self) -> int:
        """FRAMESIZE of the data frames this configuration describes."""
        return MIN_FRAME_SIZE + sum(p.data_block_size for p in self.pmus)

    @property
    def rate_hz(self) -> float:
        return float(self.data_rate) if self.data_rate > 0 else -1.0 / self.data_rate

    def pmu(self, idcode: int) -> PmuConfig:
        for p in self.pmus:
            if p.idcode == idcode:
                return p
        raise KeyError(idcode)


# ----------------------------------------------------------------------------------------------
# data frames


@dataclass(frozen=True)
class Stat:
    """STAT word of one PMU block."""
    data_error: int = DataError.GOOD                # bits 15-14
    sync_lost: bool = False                         # bit 13: PMU not in sync with a UTC source
    sorted_by_arrival: bool = False                 # bit 12: 0 by time stamp, 1 by arrival
    trigger: bool = False                           # bit 11: PMU trigger detected
    config_change: bool = False                     # bit 10: configuration changes within 1 min
    data_modified: bool = False                     # bit 9: data modified by post processing
    time_quality: int = PmuTimeQuality.NOT_USED     # bits 8-6
    unlocked_time: int = UnlockedTime.LOCKED_OR_UNDER_10S   # bits 5-4
    trigger_reason: int = TriggerReason.MANUAL      # bits 3-0

    def __post_init__(self) -> None:
        _check_int('STAT data error', self.data_error, 0, 3)
        _check_int('STAT PMU time quality', self.time_quality, 0, 7)
        _check_int('STAT unlocked time', self.unlocked_time, 0, 3)
        _check_int('STAT trigger reason', self.trigger_reason, 0, 15)
        for f in ('sync_lost', 'sorted_by_arrival', 'trigger', 'config_change', 'data_modified'):
            if not isinstance(getattr(self, f), bool):
                raise ValueError(f'STAT {f} must be a bool')

    @property
    def word(self) -> int:
        return ((self.data_error << 14) | (self.sync_lost << 13) | (self.sorted_by_arrival << 12)
                | (self.trigger << 11) | (self.config_change << 10) | (self.data_modified << 9)
                | (self.time_quality << 6) | (self.unlocked_time << 4) | self.trigger_reason)

    @classmethod
    def from_word(cls, w: int) -> 'Stat':
        return cls(data_error=w >> 14, sync_lost=bool(w & 0x2000),
                   sorted_by_arrival=bool(w & 0x1000), trigger=bool(w & 0x0800),
                   config_change=bool(w & 0x0400), data_modified=bool(w & 0x0200),
                   time_quality=(w >> 6) & 7, unlocked_time=(w >> 4) & 3, trigger_reason=w & 0xF)


@dataclass(frozen=True)
class PolarPhasor:
    """Magnitude (V or A) and angle (rad)."""
    magnitude: float
    angle: float

    @property
    def value(self) -> complex:
        return cmath.rect(self.magnitude, self.angle)


@dataclass(frozen=True)
class RectangularPhasor:
    """Real and imaginary parts (V or A)."""
    real: float
    imaginary: float

    @property
    def value(self) -> complex:
        return complex(self.real, self.imaginary)

    @property
    def magnitude(self) -> float:
        return abs(self.value)

    @property
    def angle(self) -> float:
        return math.atan2(self.imaginary, self.real)


Phasor = Union[PolarPhasor, RectangularPhasor]


@dataclass(frozen=True)
class PmuData:
    """One PMU block of a data frame, in engineering units (see the module docstring).  Phasors may
    be given as ``complex`` or either phasor class; they are sent in the configured form."""
    stat: Stat = Stat()
    phasors: tuple[Union[Phasor, complex], ...] = ()
    frequency: float = 60.0        # Hz (absolute)
    rocof: float = 0.0             # Hz/s
    analogs: tuple[float, ...] = ()
    digitals: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for attr in ('phasors', 'analogs', 'digitals'):
            _as_tuple(self, attr)
        if not isinstance(self.stat, Stat):
            raise ValueError('stat must be a Stat')
        for d in self.digitals:
            _check_int('DIGITAL word', d, 0, 0xFFFF)


@dataclass(frozen=True)
class DataFrame:
    idcode: int
    time: Timestamp
    pmus: tuple[PmuData, ...]
    version: int = VERSION_2011
    frame_type = FrameType.DATA

    def __post_init__(self) -> None:
        _as_tuple(self, 'pmus')
        _check_idcode('IDCODE', self.idcode)
        if not isinstance(self.time, Timestamp):
            raise ValueError('time must be a Timestamp')
        if not all(isinstance(p, PmuData) for p in self.pmus):
            raise ValueError('pmus must be PmuData')
        _check_version(self.version)


# ----------------------------------------------------------------------------------------------
# header and command frames


@dataclass(frozen=True)
class HeaderFrame:
    """Human-readable information about the PMU (ASCII)."""
    idcode: int
    time: Timestamp
    data: bytes = b''
    version: int = VERSION_2011
    frame_type = FrameType.HEADER

    def __post_init__(self) -> None:
        if isinstance(self.data, str):
            object.__setattr__(self, 'data', self.data.encode('ascii'))
        if not isinstance(self.data, (bytes, bytearray)):
            raise ValueError('header data must be bytes or an ASCII str')
        object.__setattr__(self, 'data', bytes(self.data))
        _check_idcode('IDCODE', self.idcode)
        if not isinstance(self.time, Timestamp):
            raise ValueError('time must be a Timestamp')
        _check_version(self.version)
        if len(self.data) > MAX_FRAME_SIZE - MIN_FRAME_SIZE:
            raise ValueError(f'header text of {len(self.data)} bytes exceeds FRAMESIZE')

    @property
    def text(self) -> str:
        return self.data.decode('ascii', errors='replace')


@dataclass(frozen=True)
class CommandFrame:
    """A command to the PMU/PDC whose stream is ``idcode``; ``extended`` is EXTFRAME (16-bit words,
    normally with ``Command.EXTENDED``)."""
    idcode: int
    time: Timestamp
    command: int
    extended: bytes = b''
    version: int = VERSION_2011
    frame_type = FrameType.COMMAND

    def __post_init__(self) -> None:
        object.__setattr__(self, 'extended', bytes(self.extended))
        _check_idcode('IDCODE', self.idcode)
        if not isinstance(self.time, Timestamp):
            raise ValueError('time must be a Timestamp')
        _check_int('CMD', self.command, 0, 0xFFFF)
        if len(self.extended) % 2:
            raise ValueError('EXTFRAME must be a whole number of 16-bit words')
        if len(self.extended) > MAX_EXTFRAME:
            raise ValueError(f'EXTFRAME of {len(self.extended)} bytes is too long')
        _check_version(self.version)


Frame = Union[DataFrame, HeaderFrame, ConfigFrame, CommandFrame]


# ----------------------------------------------------------------------------------------------
# encoder


def _wrap(frame_type: int, version: int, idcode: int, time: Timestamp, body: bytes) -> bytes:
    size = MIN_FRAME_SIZE + len(body)
    if size > MAX_FRAME_SIZE:
        raise ValueError(f'frame of {size} bytes exceeds the 16-bit FRAMESIZE')
    head = struct.pack('>BBHHII', SYNC_BYTE, (frame_type << 4) | version, size, idcode, time.soc,
                       time.fracsec_word)
    msg = head + body
    return msg + struct.pack('>H', crc_ccitt(msg))


def _pad_name(name: str) -> bytes:
    return name.encode('ascii').ljust(NAME_SIZE, b' ')


def encode_config(cfg: ConfigFrame) -> bytes:
    """CFG-2 (or CFG-1, after ``cfg.frame_type``) frame bytes."""
    if not isinstance(cfg, ConfigFrame):
        raise TypeError(f'encode_config takes a ConfigFrame, got {type(cfg).__name__}')
    parts = [struct.pack('>IH', cfg.time_base, len(cfg.pmus))]
    for p in cfg.pmus:
        parts.append(_pad_name(p.station_name))
        parts.append(struct.pack('>HHHHH', p.idcode, p.format.word, len(p.phasors), len(p.analogs),
                                 len(p.digitals)))
        parts.extend(_pad_name(n) for n in p.channel_names)
        parts.extend(struct.pack('>I', c.phunit) for c in p.phasors)
        parts.extend(struct.pack('>I', c.anunit) for c in p.analogs)
        parts.extend(struct.pack('>I', d.digunit) for d in p.digitals)
        parts.append(struct.pack('>HH', 1 if p.nominal_frequency == 50 else 0, p.cfgcnt))
    parts.append(struct.pack('>h', cfg.data_rate))
    return _wrap(cfg.frame_type, cfg.version, cfg.idcode, cfg.time, b''.join(parts))


def _int16(name: str, x: float) -> int:
    if not math.isfinite(x):
        raise ValueError(f'{name}={x!r} cannot be sent as a 16-bit integer')
    n = round(x)
    if not -0x8000 <= n <= 0x7FFF:
        raise ValueError(f'{name}={x!r} does not fit a signed 16-bit integer')
    return n


def _uint16(name: str, x: float) -> int:
    if not math.isfinite(x):
        raise ValueError(f'{name}={x!r} cannot be sent as a 16-bit integer')
    n = round(x)
    if not 0 <= n <= 0xFFFF:
        raise ValueError(f'{name}={x!r} does not fit an unsigned 16-bit integer')
    return n


def _f32(name: str, x: float) -> bytes:
    try:
        return struct.pack('>f', x)
    except (struct.error, OverflowError, TypeError) as e:
        raise ValueError(f'{name}={x!r} cannot be sent as a 32-bit float: {e}') from None


def _encode_phasor(ph: object, ch: PhasorChannel, fmt: DataFormat) -> bytes:
    if isinstance(ph, (int, float, complex)) and not isinstance(ph, bool):
        z = complex(ph)
        ph = (PolarPhasor(abs(z), cmath.phase(z)) if fmt.polar
              else RectangularPhasor(z.real, z.imag))
    if isinstance(ph, PolarPhasor) and not fmt.polar:
        ph = RectangularPhasor(ph.value.real, ph.value.imag)
    elif isinstance(ph, RectangularPhasor) and fmt.polar:
        ph = PolarPhasor(ph.magnitude, ph.angle)
    if not isinstance(ph, (PolarPhasor, RectangularPhasor)):
        raise ValueError(f'phasor {ch.name!r}: {ph!r} is not a phasor')
    if fmt.phasor_float:
        a, b = (ph.magnitude, ph.angle) if isinstance(ph, PolarPhasor) else (ph.real, ph.imaginary)
        return _f32(f'{ch.name} phasor', a) + _f32(f'{ch.name} phasor', b)
    upb = ch.unit_per_bit
    if isinstance(ph, PolarPhasor):
        return struct.pack('>Hh', _uint16(f'{ch.name} magnitude', ph.magnitude / upb),
                           _int16(f'{ch.name} angle', ph.angle * 1e4))
    return struct.pack('>hh', _int16(f'{ch.name} real', ph.real / upb),
                       _int16(f'{ch.name} imaginary', ph.imaginary / upb))


def _encode_block(d: PmuData, p: PmuConfig) -> bytes:
    if (len(d.phasors), len(d.analogs), len(d.digitals)) != (len(p.phasors), len(p.analogs),
                                                             len(p.digitals)):
        raise ValueError(
            f'PMU {p.idcode}: data has {len(d.phasors)} phasors, {len(d.analogs)} analogs, '
            f'{len(d.digitals)} digitals; its configuration {len(p.phasors)}, {len(p.analogs)}, '
            f'{len(p.digitals)}')
    f = p.format
    out = [struct.pack('>H', d.stat.word)]
    out.extend(_encode_phasor(ph, ch, f) for ph, ch in zip(d.phasors, p.phasors))
    if f.freq_float:
        out.append(_f32('FREQ', d.frequency) + _f32('DFREQ', d.rocof))
    else:
        out.append(struct.pack('>hh', _int16('FREQ', (d.frequency - p.nominal_frequency) * 1000),
                               _int16('DFREQ', d.rocof * 100)))
    for a in d.analogs:
        if f.analog_float:
            out.append(_f32('ANALOG', a))
        elif isinstance(a, int) and not isinstance(a, bool):
            out.append(struct.pack('>h', _int16('ANALOG', a)))
        else:
            raise ValueError(f'PMU {p.idcode}: integer ANALOG needs an int, got {a!r}')
    out.extend(struct.pack('>H', w) for w in d.digitals)
    return b''.join(out)


def encode_data(frame: DataFrame, config: ConfigFrame) -> bytes:
    """Data frame bytes in the layout of ``config`` (its PMU blocks in order)."""
    if not isinstance(frame, DataFrame) or not isinstance(config, ConfigFrame):
        raise TypeError('encode_data takes a DataFrame and its ConfigFrame')
    if frame.idcode != config.idcode:
        raise ValueError(f'data IDCODE {frame.idcode} but configuration IDCODE {config.idcode}')
    if len(frame.pmus) != len(config.pmus):
        raise ValueError(f'{len(frame.pmus)} PMU blocks but the configuration has '
                         f'{len(config.pmus)}')
    if frame.time.fracsec >= config.time_base:
        raise ValueError(f'FRACSEC {frame.time.fracsec} not below TIME_BASE {config.time_base}')
    body = b''.join(_encode_block(d, p) for d, p in zip(frame.pmus, config.pmus))
    return _wrap(FrameType.DATA, frame.version, frame.idcode, frame.time, body)


def encode_header_frame(frame: HeaderFrame) -> bytes:
    return _wrap(FrameType.HEADER, frame.version, frame.idcode, frame.time, frame.data)


def encode_command(frame: CommandFrame) -> bytes:
    body = struct.pack('>H', frame.command) + frame.extended
    return _wrap(FrameType.COMMAND, frame.version, frame.idcode, frame.time, body)


def encode(frame: Frame, config: Optional[ConfigFrame] = None) -> bytes:
    """Bytes of any frame (a data frame needs its configuration)."""
    if isinstance(frame, ConfigFrame):
        return encode_config(frame)
    if isinstance(frame, DataFrame):
        if config is None:
            raise ValueError('encoding a data frame needs its configuration')
        return encode_data(frame, config)
    if isinstance(frame, HeaderFrame):
        return encode_header_frame(frame)
    if isinstance(frame, CommandFrame):
        return encode_command(frame)
    raise TypeError(f'not a C37.118 frame: {type(frame).__name__}')


# ----------------------------------------------------------------------------------------------
# decoder


@dataclass(frozen=True)
class FramePrefix:
    """What the first four bytes say: frame type, version and FRAMESIZE."""
    frame_type: FrameType
    version: int
    size: int


def parse_prefix(buf: bytes, max_frame_size: int = MAX_FRAME_SIZE) -> FramePrefix:
    """Check SYNC and FRAMESIZE (needs 4 bytes); FrameError otherwise."""
    if len(buf) < 2:
        raise FrameError(Reason.TRUNCATED, f'{len(buf)} bytes, SYNC needs 2')
    if buf[0] != SYNC_BYTE:
        raise FrameError(Reason.BAD_SYNC, f'first byte 0x{buf[0]:02x}, expected 0xaa')
    b1 = buf[1]
    if b1 & 0x80:
        raise FrameError(Reason.BAD_SYNC, f'SYNC 0xaa{b1:02x}: reserved bit 7 of byte 2 is set')
    ftype, version = (b1 >> 4) & 0x7, b1 & 0x0F
    if ftype > FrameType.CFG3:
        raise FrameError(Reason.UNKNOWN_FRAME_TYPE, f'frame type {ftype} in SYNC 0xaa{b1:02x}')
    if version not in SUPPORTED_VERSIONS:
        raise FrameError(Reason.UNSUPPORTED_VERSION,
                         f'version {version} in SYNC 0xaa{b1:02x} (supported: 1 = 2005, 2 = 2011)')
    if len(buf) < 4:
        raise FrameError(Reason.TRUNCATED, f'{len(buf)} bytes, FRAMESIZE needs 4')
    size = (buf[2] << 8) | buf[3]
    if size < MIN_FRAME_SIZE:
        raise FrameError(Reason.FRAMESIZE_TOO_SMALL,
                         f'FRAMESIZE {size} < {MIN_FRAME_SIZE} (common header and CHK)')
    if size > max_frame_size:
        raise FrameError(Reason.FRAMESIZE_TOO_LARGE, f'FRAMESIZE {size} > limit {max_frame_size}')
    return FramePrefix(FrameType(ftype), version, size)


class _Cursor:
    """Bounds-checked big-endian reads over the frame body (between FRACSEC and CHK)."""

    def __init__(self, buf: bytes, start: int, end: int, reason: str, what: str):
        self.buf, self.pos, self.end = buf, start, end
        self.reason, self.what = reason, what

    def remaining(self) -> int:
        return self.end - self.pos

    def take(self, n: int, field: str) -> bytes:
        if self.pos + n > self.end:
            raise FrameError(self.reason, f'{self.what}: {field} needs {n} bytes, '
                                          f'{self.end - self.pos} left before CHK')
        out = self.buf[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str, field: str) -> tuple:
        return struct.unpack(fmt, self.take(struct.calcsize(fmt), field))


def _field(fn, *args):
    """Run a dataclass constructor on wire values; its ValueError becomes FrameError(bad_field)."""
    try:
        return fn(*args)
    except FrameError:
        raise
    except ValueError as e:
        raise FrameError(Reason.BAD_FIELD, str(e)) from None


def _name(raw: bytes, what: str) -> str:
    if not raw.isascii():
        raise FrameError(Reason.BAD_FIELD, f'{what} {raw!r} is not ASCII')
    return raw.decode('ascii').rstrip(' ')


def _float(raw: bytes, field: str) -> float:
    (bits,) = struct.unpack('>I', raw)
    if (bits & 0x7F800000) == 0x7F800000 and (bits & 0x007FFFFF) and not bits & 0x00400000:
        # a signalling NaN would come back quiet: refuse rather than re-encode different bytes
        raise FrameError(Reason.BAD_FIELD, f'{field} is a signalling NaN (0x{bits:08x})')
    return struct.unpack('>f', raw)[0]


def _decode_config(buf: bytes, pre: FramePrefix, idcode: int, time: Timestamp) -> ConfigFrame:
    end = pre.size - CHK_SIZE
    cur = _Cursor(buf, COMMON_HEADER_SIZE, end, Reason.BAD_CONFIG, 'configuration frame')
    tb_word, num_pmu = cur.unpack('>IH', 'TIME_BASE, NUM_PMU')
    if tb_word >> 24:
        raise FrameError(Reason.BAD_FIELD, f'TIME_BASE 0x{tb_word:08x}: bits 31-24 must be 0')
    time_base = tb_word & MAX_TIME_BASE
    if time_base == 0:
        raise FrameError(Reason.BAD_CONFIG, 'TIME_BASE 0')
    if num_pmu == 0:
        raise FrameError(Reason.BAD_CONFIG, 'NUM_PMU 0')
    if num_pmu * _PMU_FIXED_SIZE + 2 > cur.remaining():
        raise FrameError(Reason.BAD_CONFIG,
                         f'NUM_PMU {num_pmu} needs at least {num_pmu * _PMU_FIXED_SIZE + 2} bytes, '
                         f'the frame has {cur.remaining()}')
    pmus = []
    for k in range(num_pmu):
        stn = _name(cur.take(NAME_SIZE, 'STN'), 'station name')
        pid, fmt_word, phnmr, annmr, dgnmr = cur.unpack('>HHHHH', 'IDCODE..DGNMR')
        need = _pmu_config_size(phnmr, annmr, dgnmr) - NAME_SIZE - 10
        avail = cur.remaining() - 2 - (num_pmu - k - 1) * _PMU_FIXED_SIZE
        if need > avail:
            raise FrameError(Reason.BAD_CONFIG,
                             f'PMU block {k} ({stn!r}): PHNMR {phnmr}, ANNMR {annmr}, DGNMR {dgnmr} '
                             f'need {need} more bytes, only {avail} fit in FRAMESIZE {pre.size}')
        fmt = _field(DataFormat.from_word, fmt_word)
        names = [_name(cur.take(NAME_SIZE, 'CHNAM'), 'channel name')
                 for _ in range(phnmr + annmr + 16 * dgnmr)]
        phasors = []
        for i in range(phnmr):
            (w,) = cur.unpack('>I', 'PHUNIT')
            if w >> 24 > 1:
                raise FrameError(Reason.BAD_FIELD,
                                 f'PHUNIT 0x{w:08x}: type byte {w >> 24} (0 voltage, 1 current)')
            if not fmt.phasor_float and not w & 0xFFFFFF:
                raise FrameError(Reason.BAD_CONFIG,
                                 f'PHUNIT scale 0 for integer phasor {names[i]!r}')
            phasors.append(_field(PhasorChannel, names[i], w >> 24, w & 0xFFFFFF))
        analogs = []
        for i in range(annmr):
            (w,) = cur.unpack('>I', 'ANUNIT')
            scale = w & 0xFFFFFF
            if scale & 0x800000:
                scale -= 0x1000000
            analogs.append(_field(AnalogChannel, names[phnmr + i], w >> 24, scale))
        digitals = []
        for i in range(dgnmr):
            (w,) = cur.unpack('>I', 'DIGUNIT')
            base = phnmr + annmr + 16 * i
            digitals.append(_field(DigitalWord, tuple(names[base:base + 16]), w >> 16, w & 0xFFFF))
        fnom_word, cfgcnt = cur.unpack('>HH', 'FNOM, CFGCNT')
        if fnom_word & 0xFFFE:
            raise FrameError(Reason.BAD_FIELD, f'FNOM 0x{fnom_word:04x}: bits 15-1 are reserved')
        pmus.append(_field(lambda: PmuConfig(
            station_name=stn, idcode=pid, phasors=tuple(phasors), analogs=tuple(analogs),
            digitals=tuple(digitals), format=fmt, nominal_frequency=50 if fnom_word & 1 else 60,
            cfgcnt=cfgcnt)))
    (data_rate,) = cur.unpack('>h', 'DATA_RATE')
    if cur.remaining():
        raise FrameError(Reason.SIZE_MISMATCH,
                         f'{cur.remaining()} bytes after DATA_RATE (FRAMESIZE {pre.size}, '
                         f'NUM_PMU {num_pmu})')
    if data_rate == 0 or data_rate == -32768:
        raise FrameError(Reason.BAD_CONFIG, f'DATA_RATE {data_rate}')
    try:
        return ConfigFrame(idcode=idcode, time=time, time_base=time_base, pmus=tuple(pmus),
                           data_rate=data_rate, frame_type=pre.frame_type, version=pre.version)
    except ValueError as e:
        raise FrameError(Reason.BAD_CONFIG, str(e)) from None


def _decode_data(buf: bytes, pre: FramePrefix, idcode: int, time: Timestamp,
                 config: Optional[ConfigFrame]) -> DataFrame:
    if config is None:
        raise FrameError(Reason.CONFIG_REQUIRED,
                         f'data frame of stream {idcode}: decoding needs its configuration frame')
    if not isinstance(config, ConfigFrame):
        raise TypeError(f'config must be a ConfigFrame, got {type(config).__name__}')
    if idcode != config.idcode:
        raise FrameError(Reason.CONFIG_MISMATCH,
                         f'data frame IDCODE {idcode}, configuration IDCODE {config.idcode}')
    if pre.size != config.data_frame_size:
        raise FrameError(Reason.SIZE_MISMATCH,
                         f'data frame FRAMESIZE {pre.size}, configuration CFGCNT '
                         f'{[p.cfgcnt for p in config.pmus]} implies {config.data_frame_size}')
    if time.fracsec >= config.time_base:
        raise FrameError(Reason.BAD_FIELD,
                         f'FRACSEC {time.fracsec} not below TIME_BASE {config.time_base}')
    cur = _Cursor(buf, COMMON_HEADER_SIZE, pre.size - CHK_SIZE, Reason.SIZE_MISMATCH, 'data frame')
    blocks = []
    for p in config.pmus:
        f = p.format
        (stat_word,) = cur.unpack('>H', 'STAT')
        phasors: list = []
        for ch in p.phasors:
            if f.phasor_float:
                raw = cur.take(8, 'phasor')
                a, b = _float(raw[:4], ch.name), _float(raw[4:], ch.name)
                phasors.append(PolarPhasor(a, b) if f.polar else RectangularPhasor(a, b))
            elif f.polar:
                mag, ang = cur.unpack('>Hh', 'phasor')
                phasors.append(PolarPhasor(mag * ch.unit_per_bit, ang * 1e-4))
            else:
                re, im = cur.unpack('>hh', 'phasor')
                phasors.append(RectangularPhasor(re * ch.unit_per_bit, im * ch.unit_per_bit))
        if f.freq_float:
            freq, dfreq = _float(cur.take(4, 'FREQ'), 'FREQ'), _float(cur.take(4, 'DFREQ'), 'DFREQ')
        else:
            fr, df = cur.unpack('>hh', 'FREQ, DFREQ')
            freq, dfreq = p.nominal_frequency + fr / 1000, df / 100
        if f.analog_float:
            analogs = tuple(_float(cur.take(4, 'ANALOG'), 'ANALOG') for _ in p.analogs)
        else:
            analogs = tuple(cur.unpack('>h', 'ANALOG')[0] for _ in p.analogs)
        digitals = tuple(cur.unpack('>H', 'DIGITAL')[0] for _ in p.digitals)
        blocks.append(PmuData(stat=Stat.from_word(stat_word), phasors=tuple(phasors),
                              frequency=freq, rocof=dfreq, analogs=analogs, digitals=digitals))
    return DataFrame(idcode=idcode, time=time, pmus=tuple(blocks), version=pre.version)


def decode(buf: bytes, config: Optional[ConfigFrame] = None, *,
           max_frame_size: int = MAX_FRAME_SIZE) -> Frame:
    """Decode exactly one whole frame.  A data frame needs ``config``, the CFG-2 of its stream.

    Raises :class:`FrameError` (never anything else for bad bytes) with a :class:`Reason`.
    """
    if not isinstance(buf, (bytes, bytearray, memoryview)):
        raise TypeError(f'decode takes bytes, got {type(buf).__name__}')
    buf = bytes(buf)
    pre = parse_prefix(buf, max_frame_size)
    if len(buf) < pre.size:
        raise FrameError(Reason.TRUNCATED, f'FRAMESIZE {pre.size} but only {len(buf)} bytes')
    if len(buf) > pre.size:
        raise FrameError(Reason.TRAILING_BYTES,
                         f'FRAMESIZE {pre.size} but {len(buf)} bytes given (one frame expected)')
    (chk,) = struct.unpack_from('>H', buf, pre.size - CHK_SIZE)
    computed = crc_ccitt(buf[:pre.size - CHK_SIZE])
    if chk != computed:
        raise FrameError(Reason.CRC_MISMATCH, f'CHK 0x{chk:04x} in frame, computed 0x{computed:04x}')
    if pre.frame_type == FrameType.CFG3:
        raise FrameError(Reason.UNSUPPORTED, 'CFG-3 configuration frames are not supported')
    idcode, soc, fracsec_word = struct.unpack_from('>HII', buf, 4)
    time = _field(Timestamp.from_fracsec_word, soc, fracsec_word)
    if not 1 <= idcode <= 0xFFFE:
        raise FrameError(Reason.BAD_FIELD, f'IDCODE {idcode} is reserved (valid: 1..65534)')
    body = buf[COMMON_HEADER_SIZE:pre.size - CHK_SIZE]
    if pre.frame_type in (FrameType.CFG1, FrameType.CFG2):
        return _decode_config(buf, pre, idcode, time)
    if pre.frame_type == FrameType.DATA:
        return _decode_data(buf, pre, idcode, time, config)
    if pre.frame_type == FrameType.HEADER:
        return HeaderFrame(idcode=idcode, time=time, data=body, version=pre.version)
    # command
    if len(body) < 2:
        raise FrameError(Reason.SIZE_MISMATCH, f'command frame of {pre.size} bytes has no CMD')
    if len(body) % 2:
        raise FrameError(Reason.BAD_FIELD, 'EXTFRAME is not a whole number of 16-bit words')
    (cmd,) = struct.unpack_from('>H', body)
    return CommandFrame(idcode=idcode, time=time, command=cmd, extended=body[2:],
                        version=pre.version)


def frame_fields(frame: Frame) -> dict:
    """Shallow field dict of a frame (for logging)."""
    return {f.name: getattr(frame, f.name) for f in fields(frame)}


__all__ = [
    'AnalogChannel', 'AnalogKind', 'Command', 'CommandFrame', 'ConfigFrame', 'DataError',
    'DataFormat', 'DataFrame', 'DigitalWord', 'Frame', 'FrameError', 'FramePrefix', 'FrameType',
    'HeaderFrame', 'MAX_FRAME_SIZE', 'MessageTimeQuality', 'MIN_FRAME_SIZE', 'Phasor',
    'PhasorChannel', 'PhasorKind', 'PmuConfig', 'PmuData', 'PmuTimeQuality', 'PolarPhasor',
    'Reason', 'RectangularPhasor', 'Stat', 'Timestamp', 'TriggerReason', 'UnlockedTime',
    'VERSION_2005', 'VERSION_2011', 'decode', 'encode', 'encode_command', 'encode_config',
    'encode_data', 'encode_header_frame', 'parse_prefix',
]
