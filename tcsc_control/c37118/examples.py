"""Example streams (a single PMU and a three-block PDC) for tests, docs and interoperability checks."""
from __future__ import annotations

import math

from tcsc_control.c37118.frames import (AnalogChannel, AnalogKind, ConfigFrame, DataFormat,
                                        DataFrame, DigitalWord, PhasorChannel, PhasorKind,
                                        PmuConfig, PmuData, PolarPhasor, RectangularPhasor, Stat,
                                        Timestamp)

EXAMPLE_SOC = 1_700_000_000            # 2023-11-14T22:13:20Z
EXAMPLE_TIME_BASE = 1_000_000


def _digital(prefix: str) -> DigitalWord:
    return DigitalWord(tuple(f'{prefix}{i:02d}' for i in range(16)), normal=0x0003, valid=0xFFF0)


def example_pmu(idcode: int, station: str, fmt: DataFormat = DataFormat(),
                nominal_frequency: int = 60, cfgcnt: int = 1) -> PmuConfig:
    """Three phase voltages (~230 kV line-to-neutral full scale 300 kV), one current, one analog,
    one digital word."""
    v_scale = PhasorChannel.scale_for(300_000.0)      # 915 ... x 1e-5 V per bit
    i_scale = PhasorChannel.scale_for(3_000.0)
    return PmuConfig(
        station_name=station, idcode=idcode, format=fmt, nominal_frequency=nominal_frequency,
        cfgcnt=cfgcnt,
        phasors=(PhasorChannel('VA', PhasorKind.VOLTAGE, v_scale),
                 PhasorChannel('VB', PhasorKind.VOLTAGE, v_scale),
                 PhasorChannel('VC', PhasorKind.VOLTAGE, v_scale),
                 PhasorChannel('I LINE 1', PhasorKind.CURRENT, i_scale)),
        analogs=(AnalogChannel('P LINE 1', AnalogKind.RMS, 1000),),
        digitals=(_digital('BRK'),))


def example_config(idcode: int = 7, fmt: DataFormat = DataFormat(), data_rate: int = 30,
                   soc: int = EXAMPLE_SOC) -> ConfigFrame:
    return ConfigFrame(idcode=idcode, time=Timestamp(soc, 0), time_base=EXAMPLE_TIME_BASE,
                       pmus=(example_pmu(idcode, 'BUS 3 PMU', fmt),), data_rate=data_rate)


def example_pdc_config(idcode: int = 100, soc: int = EXAMPLE_SOC) -> ConfigFrame:
    """Three PMU blocks with different formats and nominal frequencies, as a PDC would send."""
    return ConfigFrame(
        idcode=idcode, time=Timestamp(soc, 0), time_base=EXAMPLE_TIME_BASE, data_rate=-2,
        pmus=(example_pmu(11, 'INT POLAR 60', DataFormat(polar=True)),
              example_pmu(12, 'FLOAT RECT 50', DataFormat(polar=False, phasor_float=True,
                                                          analog_float=True, freq_float=True),
                          nominal_frequency=50, cfgcnt=4),
              example_pmu(13, 'INT RECT 60', DataFormat(polar=False, freq_float=True))))


def example_data(cfg: ConfigFrame, k: int = 0, stat: Stat = Stat()) -> DataFrame:
    """Sample ``k`` of a balanced set with a slow angle drift, valid for every format of ``cfg``
    (integer formats: exactly representable after quantization)."""
    if cfg.data_rate > 0:
        ticks = k * cfg.time_base // cfg.data_rate
        soc, fracsec = cfg.time.soc + ticks // cfg.time_base, ticks % cfg.time_base
    else:
        soc, fracsec = cfg.time.soc - k * cfg.data_rate, 0
    blocks = []
    for p in cfg.pmus:
        theta = 0.01 * k
        phasors = []
        for n, ch in enumerate(p.phasors):
            mag = (190_000.0 if ch.kind == PhasorKind.VOLTAGE else 850.0) + 10.0 * n
            ang = math.remainder(theta - 2 * math.pi * n / 3, 2 * math.pi)
            if not p.format.phasor_float:      # on the integer grid
                mag = round(mag / ch.unit_per_bit) * ch.unit_per_bit
                ang = round(ang * 1e4) * 1e-4
            z = PolarPhasor(mag, ang)
            if not p.format.polar:
                z = RectangularPhasor(z.value.real, z.value.imag)
            phasors.append(z)
        freq = p.nominal_frequency + 0.012 - 0.001 * (k % 5)
        rocof = -0.25 + 0.01 * (k % 3)
        analogs = tuple(123.5 + k if p.format.analog_float else 1234 + k for _ in p.analogs)
        blocks.append(PmuData(stat=stat, phasors=tuple(phasors), frequency=freq, rocof=rocof,
                              analogs=analogs, digitals=tuple(0x00F0 | (k & 0xF) for _ in p.digitals)))
    return DataFrame(idcode=cfg.idcode, time=Timestamp(soc, fracsec), pmus=tuple(blocks))
