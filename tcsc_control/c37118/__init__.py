"""IEEE C37.118.2-2011 synchrophasors (ROS-free): frames, CRC, stream framing (this package's
names); ``mapping`` (grid/pmu_frames <-> C37.118.2), ``server`` (PmuServer), ``client``
(PdcClient) as submodules.

See ``docs/c37118.md``.
"""
from tcsc_control.c37118.crc import crc_ccitt
from tcsc_control.c37118.frames import (MAX_FRAME_SIZE, MIN_FRAME_SIZE, VERSION_2005,
                                        VERSION_2011, AnalogChannel, AnalogKind, Command,
                                        CommandFrame, ConfigFrame, DataError, DataFormat,
                                        DataFrame, DigitalWord, Frame, FrameError, FramePrefix,
                                        FrameType, HeaderFrame, MessageTimeQuality, Phasor,
                                        PhasorChannel, PhasorKind, PmuConfig, PmuData,
                                        PmuTimeQuality, PolarPhasor, Reason, RectangularPhasor,
                                        Stat, Timestamp, TriggerReason, UnlockedTime, decode,
                                        encode, encode_command, encode_config, encode_data,
                                        encode_header_frame, parse_prefix)
from tcsc_control.c37118.reader import FrameReader, StreamDecoder

__all__ = [
    'AnalogChannel', 'AnalogKind', 'Command', 'CommandFrame', 'ConfigFrame', 'DataError',
    'DataFormat', 'DataFrame', 'DigitalWord', 'Frame', 'FrameError', 'FramePrefix', 'FrameReader',
    'FrameType', 'HeaderFrame', 'MAX_FRAME_SIZE', 'MIN_FRAME_SIZE', 'MessageTimeQuality', 'Phasor',
    'PhasorChannel', 'PhasorKind', 'PmuConfig', 'PmuData', 'PmuTimeQuality', 'PolarPhasor',
    'Reason', 'RectangularPhasor', 'Stat', 'StreamDecoder', 'Timestamp', 'TriggerReason',
    'UnlockedTime', 'VERSION_2005', 'VERSION_2011', 'crc_ccitt', 'decode', 'encode',
    'encode_command', 'encode_config', 'encode_data', 'encode_header_frame', 'parse_prefix',
]
