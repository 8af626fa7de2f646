"""pyPMU (PyPI ``synchrophasor`` 1.0.0a0) as an independent third-party oracle for the codec.

pyPMU is not a dependency of tcsc_wac: as published it breaks on Python >= 3.10
(``collections.Sequence``), and its decoder has known bugs (FRACSEC masked to 23 bits, STAT time
quality / unlock time / user trigger reasons looked up unshifted, DIGUNIT first mask unshifted,
ANUNIT types 65-255 refused, a nonzero DIGUNIT normal-status mask refused).  The comparisons below stay inside what it gets right.  The test
uses an installed copy if there is one, else ``$TCSC_WAC_PYPMU_DIR`` (default ``/tmp/pypmu``,
``pip install --no-deps --target /tmp/pypmu synchrophasor==1.0.0a0``), patches
``collections.Sequence`` for the duration of the module, and skips when neither is found.
"""
from __future__ import annotations

import collections
import collections.abc
import importlib
import os
import struct
import sys

import pytest

from tcsc_control.c37118 import (AnalogChannel, AnalogKind, ConfigFrame, DataFormat, DataFrame,
                                 DigitalWord, PhasorChannel, PhasorKind, PmuConfig, PmuData,
                                 RectangularPhasor, Stat, Timestamp, decode, encode_config,
                                 encode_data)
from tcsc_control.c37118.examples import (EXAMPLE_SOC, example_config, example_data,
                                          example_pdc_config, example_pmu)


@pytest.fixture(scope='module')
def pypmu():
    with pytest.MonkeyPatch.context() as mp:
        if not hasattr(collections, 'Sequence'):
            mp.setattr(collections, 'Sequence', collections.abc.Sequence, raising=False)
        try:
            frame = importlib.import_module('synchrophasor.frame')
        except ImportError:
            where = os.environ.get('TCSC_WAC_PYPMU_DIR', '/tmp/pypmu')
            if not os.path.isdir(os.path.join(where, 'synchrophasor')):
                pytest.skip('pyPMU oracle unavailable: pip install --no-deps --target /tmp/pypmu '
                            'synchrophasor==1.0.0a0 (or set TCSC_WAC_PYPMU_DIR)')
            mp.syspath_prepend(where)
            frame = importlib.import_module('synchrophasor.frame')
        yield frame
        for name in [m for m in sys.modules if m == 'synchrophasor' or m.startswith('synchrophasor.')]:
            del sys.modules[name]


def pypmu_safe(cfg: ConfigFrame) -> ConfigFrame:
    """pyPMU's decoder keeps the DIGUNIT normal-status mask unshifted and then refuses it as out of
    range: compare with normal-status masks of 0 only."""
    pmus = tuple(PmuConfig(**{**p.__dict__, 'digitals': tuple(
        DigitalWord(d.names, 0, d.valid) for d in p.digitals)}) for p in cfg.pmus)
    return ConfigFrame(**{**cfg.__dict__, 'pmus': pmus})


def _as_list(x, n):
    return x if n > 1 else [x]


def check_config_against_pypmu(pypmu, cfg: ConfigFrame):
    b = encode_config(cfg)
    assert pypmu.CommonFrame._check_crc(b)
    theirs = pypmu.ConfigFrame2.convert2frame(b)
    n = len(cfg.pmus)
    assert theirs.get_id_code() == cfg.idcode
    assert theirs.get_time_base() == cfg.time_base
    assert theirs.get_num_pmu() == n
    assert theirs.get_data_rate() == cfg.data_rate
    assert theirs.get_soc() == cfg.time.soc
    fr, ldir, locc, lpen, tq = theirs.get_frasec()
    assert fr == cfg.time.fracsec and tq == cfg.time.time_quality
    assert (ldir == '-', locc, lpen) == (cfg.time.leap_second_delete,
                                         cfg.time.leap_second_occurred,
                                         cfg.time.leap_second_pending)
    fields = dict(
        stn=_as_list(theirs.get_station_name(), n), ids=_as_list(theirs.get_stream_id_code(), n),
        fmt=_as_list(theirs.get_data_format(), n), ph=_as_list(theirs.get_phasor_num(), n),
        an=_as_list(theirs.get_analog_num(), n), dg=_as_list(theirs.get_digital_num(), n),
        names=_as_list(theirs.get_channel_names(), n) if n > 1 else [theirs.get_channel_names()],
        phu=theirs.get_ph_units() if n > 1 else [theirs.get_ph_units()],
        anu=theirs.get_analog_units() if n > 1 else [theirs.get_analog_units()],
        dgu=theirs.get_digital_units() if n > 1 else [theirs.get_digital_units()],
        fnom=_as_list(theirs.get_fnom(), n), cnt=_as_list(theirs.get_cfg_count(), n))
    for i, p in enumerate(cfg.pmus):
        f = p.format
        assert fields['stn'][i].rstrip(' ') == p.station_name
        assert fields['ids'][i] == p.idcode
        assert tuple(fields['fmt'][i]) == (f.polar, f.phasor_float, f.analog_float, f.freq_float)
        assert (fields['ph'][i], fields['an'][i], fields['dg'][i]) == (
            len(p.phasors), len(p.analogs), len(p.digitals))
        assert [s.rstrip(' ') for s in fields['names'][i]] == list(p.channel_names)
        assert fields['phu'][i] == [(c.scale, 'i' if c.kind == PhasorKind.CURRENT else 'v')
                                    for c in p.phasors]
        kinds = {0: 'pow', 1: 'rms', 2: 'peak'}
        assert fields['anu'][i] == [(c.scale, kinds[c.kind]) for c in p.analogs]
        assert [(a >> 16, b) for a, b in fields['dgu'][i]] == [(d.normal, d.valid)
                                                               for d in p.digitals]
        assert fields['fnom'][i] == p.nominal_frequency
        assert fields['cnt'][i] == p.cfgcnt
    return theirs


def test_our_configs_decoded_by_pypmu(pypmu):
    cfg = pypmu_safe(example_config())
    check_config_against_pypmu(pypmu, cfg)
    check_config_against_pypmu(pypmu, pypmu_safe(example_pdc_config()))
    t = Timestamp(cfg.time.soc, 654_321, leap_second_delete=True, leap_second_pending=True,
                  time_quality=9)
    check_config_against_pypmu(pypmu, ConfigFrame(**{**cfg.__dict__, 'time': t,
                                                     'data_rate': -10}))


def _int_freq_pdc() -> ConfigFrame:
    pmus = tuple(example_pmu(11 + i, f'PMU {i}', fmt, nominal_frequency=fn)
                 for i, (fmt, fn) in enumerate([(DataFormat(True, False, False, False), 60),
                                                (DataFormat(False, True, True, False), 50),
                                                (DataFormat(False, False, True, False), 60)]))
    return ConfigFrame(idcode=100, time=Timestamp(EXAMPLE_SOC), time_base=1_000_000, pmus=pmus,
                       data_rate=50)


# pyPMU reads a floating-point FREQ as a deviation from nominal (it refuses values beyond
# +-32.767), where C37.118.2-2011 and Wireshark take the actual frequency: integer FREQ only.
@pytest.mark.parametrize('cfg', [example_config(), _int_freq_pdc(),
                                 example_config(fmt=DataFormat(False, False, False, False)),
                                 example_config(fmt=DataFormat(True, True, True, False))],
                         ids=['int-polar', 'pdc', 'int-rect', 'float-polar'])
def test_our_data_frames_decoded_by_pypmu(pypmu, cfg):
    cfg = pypmu_safe(cfg)
    theirs_cfg = pypmu.ConfigFrame2.convert2frame(encode_config(cfg))
    stat = Stat(sync_lost=True, trigger=True, data_modified=True, trigger_reason=5)
    for k in range(3):
        ours = example_data(cfg, k, stat=stat)
        b = encode_data(ours, cfg)
        theirs = pypmu.DataFrame.convert2frame(b, theirs_cfg)
        n = len(cfg.pmus)
        assert theirs.get_soc() == ours.time.soc and theirs.get_frasec()[0] == ours.time.fracsec
        stats = theirs.get_stat() if n > 1 else [theirs.get_stat()]
        meas = theirs.get_measurements()['measurements']
        freqs = theirs.get_freq() if n > 1 else [theirs.get_freq()]
        dfreqs = theirs.get_dfreq() if n > 1 else [theirs.get_dfreq()]
        decoded = decode(b, cfg)
        for i, (p, d) in enumerate(zip(cfg.pmus, decoded.pmus)):
            # (pyPMU's "sync" flag is inverted between its encoder and decoder: not compared)
            ok, _sync, sorting, trig, chg, mod, _tq, _unl, reason = stats[i]
            assert (ok, sorting, trig, chg, mod, reason) == (
                'ok', 'timestamp', True, False, True, 'df/dt_high')
            # pyPMU's get_phasors: polar, V/A and rad after PHUNIT scaling; for integer polar data
            # it scales the angle by PHUNIT too (instead of 10^-4 rad per bit): undo that
            for (mag, ang), ph, ch in zip(meas[i]['phasors'], d.phasors, p.phasors):
                assert mag == pytest.approx(ph.magnitude, rel=1e-9, abs=1e-6)
                if p.format.polar and not p.format.phasor_float:
                    ang = ang / ch.unit_per_bit * 1e-4
                assert ang == pytest.approx(ph.angle, abs=1e-9)
            assert freqs[i] == round((d.frequency - p.nominal_frequency) * 1000)   # mHz
            assert dfreqs[i] == round(d.rocof * 100)
            assert meas[i]['analog'] == pytest.approx(list(d.analogs))
            assert meas[i]['digital'] == list(d.digitals)


def test_pypmu_ieee_example_decoded_by_us(pypmu):
    """pyPMU's rendering of the standard's example CFG-2 and data frame (version 1 frames)."""
    names = ['VA', 'VB', 'VC', 'I1', 'ANALOG1', 'ANALOG2', 'ANALOG3'] + [
        f'BREAKER {c} STATUS' for c in '123456789ABCDEFG']
    theirs_cfg = pypmu.ConfigFrame2(7734, 1000000, 1, 'Station A', 7734,
                                    (False, False, True, False), 4, 3, 1, names,
                                    [(915527, 'v'), (915527, 'v'), (915527, 'v'), (45776, 'i')],
                                    [(1, 'pow'), (1, 'rms'), (1, 'peak')], [(0x0000, 0xffff)],
                                    60, 22, 30, soc=1149577200, frasec=(463000, '+', False, False, 0))
    b = theirs_cfg.convert2bytes()
    cfg = decode(b)
    assert encode_config(cfg) == b                     # byte-identical on re-encoding
    assert cfg.version == 1 and cfg.idcode == 7734 and cfg.time_base == 1_000_000
    p = cfg.pmus[0]
    assert p.station_name == 'Station A' and p.idcode == 7734 and p.cfgcnt == 22
    assert p.format == DataFormat(polar=False, phasor_float=False, analog_float=True,
                                  freq_float=False)
    assert p.phasors[3] == PhasorChannel('I1', PhasorKind.CURRENT, 45776)
    assert p.analogs == (AnalogChannel('ANALOG1', AnalogKind.POINT_ON_WAVE, 1),
                         AnalogChannel('ANALOG2', AnalogKind.RMS, 1),
                         AnalogChannel('ANALOG3', AnalogKind.PEAK, 1))
    assert p.digitals == (DigitalWord(tuple(names[7:]), 0x0000, 0xFFFF),)
    assert (cfg.time.soc, cfg.time.fracsec, cfg.data_rate) == (1149577200, 463000, 30)

    theirs_data = pypmu.DataFrame(7734, ('ok', True, 'timestamp', False, False, False, 0, '<10', 0),
                                  [(14635, 0), (-7318, -12676), (-7318, 12675), (1092, 0)],
                                  2500, 0, [100.1, 1000.2, 10000.3], [0x3c12], theirs_cfg,
                                  soc=1149580800, frasec=16817)
    db = theirs_data.convert2bytes()
    d = decode(db, cfg)
    assert encode_data(d, cfg) == db
    blk = d.pmus[0]
    assert blk.stat == Stat()
    assert blk.phasors[0] == RectangularPhasor(14635 * 9.15527, 0.0)
    assert blk.phasors[3].real == pytest.approx(1092 * 0.45776)
    assert blk.frequency == pytest.approx(62.5) and blk.rocof == 0.0     # 60 Hz + 2500 mHz
    assert blk.analogs == pytest.approx((100.1, 1000.2, 10000.3), rel=1e-6)
    assert blk.digitals == (0x3C12,)
    assert (d.time.soc, d.time.fracsec) == (1149580800, 16817)
    # the DataFrame here is ours: build the same one and compare bytes with pyPMU's
    mine = DataFrame(7734, Timestamp(1149580800, 16817), (PmuData(
        phasors=blk.phasors, frequency=62.5, rocof=0.0, analogs=blk.analogs,
        digitals=(0x3C12,)),), version=1)
    assert encode_data(mine, cfg) == db
    assert struct.unpack_from('>H', db, 0)[0] == 0xAA01
