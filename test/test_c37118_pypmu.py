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


# ------------------------------------------------------------------------------------------------
# the protocol, both directions: pyPMU's Pmu feeding our PdcClient, pyPMU's Pdc reading our server

def _pypmu_dir() -> str:
    """The directory holding the ``synchrophasor`` package (found, not imported)."""
    import importlib.util

    where = os.environ.get('TCSC_WAC_PYPMU_DIR', '/tmp/pypmu')
    if os.path.isdir(os.path.join(where, 'synchrophasor')):
        return where
    spec = importlib.util.find_spec('synchrophasor')
    if spec is None or not spec.origin:
        pytest.skip('pyPMU unavailable: pip install --no-deps --target /tmp/pypmu '
                    'synchrophasor==1.0.0a0 (or set TCSC_WAC_PYPMU_DIR)')
    return os.path.dirname(os.path.dirname(spec.origin))


#: pyPMU's Pmu in its own process (it forks a handler per client): serves one PMU block, 'pmu3'
#: of the four-machine case (bus voltage, circuit 3-7 and generator 3 currents), float polar
#: phasors, integer FREQ/DFREQ (pyPMU writes a float FREQ as the deviation from nominal, not the
#: frequency C37.118.2-2011 asks for), float analogs (none: pyPMU's send_data breaks on an empty
#: integer analog list), time stamps on the 60 fps grid after SOC0.
PYPMU_SERVER = r'''
import collections, collections.abc, sys, time
collections.Sequence = collections.abc.Sequence
from synchrophasor.pmu import Pmu
from synchrophasor.frame import ConfigFrame2, DataFrame
SOC0, N, VB, IB = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
pmu = Pmu(pmu_id=60000, data_rate=60, port=0, ip="127.0.0.1", set_timestamp=False)
pmu.logger.setLevel("WARNING")
cfg = ConfigFrame2(60000, 1000000, 1, "pmu3", 3, (True, True, True, False), 3, 0, 0,
                   ["V BUS3", "I 3-7:1", "I GEN3"], [(0, "v"), (0, "i"), (0, "i")], [], [],
                   60, 1, 60, soc=SOC0, frasec=0)
pmu.set_configuration(cfg)
pmu.set_header("pyPMU serving pmu3")
pmu.run()
print(pmu.socket.getsockname()[1], flush=True)
while not pmu.client_buffers:
    time.sleep(0.01)
for k in range(N):
    v, th = (1.0 + 0.001 * k) * VB, -0.5 + 0.01 * k
    i1, i2 = (0.7 + 0.002 * k) * IB, (0.6 - 0.001 * k) * IB
    # (Pmu.send_data drops its soc/frasec arguments and stamps the wall clock: build the frame)
    pmu.send(DataFrame(60000, ("ok", True, "timestamp", False, False, False, 0, "<10", 0),
                       [(v, th), (i1, th - 0.2), (i2, th + 0.1)], 12 - k, -25 + k, [], [], cfg,
                       soc=SOC0 + k // 60, frasec=(round((k % 60) * 1e6 / 60), "+", False, False, 0)))
    # (the tuple form: pyPMU takes an integer FRACSEC of 0 for "none" and stamps the wall clock)
time.sleep(30)
'''


def _pmu3_layout():
    from tcsc_control.c37118.mapping import StreamLayout
    from tcsc_sim.case import load_case
    from tcsc_sim.measurement.pmu import PmuPlacement

    case = load_case('four_machine')
    pl = PmuPlacement.from_dict({'pmus': [{'bus': 3, 'name': 'pmu3', 'branches': ['3-7'],
                                           'generators': [3]}]}, case)
    return StreamLayout.from_case(case, pl, rate_fps=60, h_s=1 / 60)


def test_pypmu_pmu_feeds_our_pdc_client(tmp_path):
    import subprocess
    import time

    from tcsc_control.c37118.client import ClientOptions, PdcClient

    where = _pypmu_dir()
    lay = _pmu3_layout()
    st = lay.stations[0]
    n = 30
    env = dict(os.environ)
    env['PYTHONPATH'] = where + os.pathsep + env.get('PYTHONPATH', '')
    proc = subprocess.Popen([sys.executable, '-c', PYPMU_SERVER, str(lay.soc_epoch), str(n),
                             repr(st.v_base), repr(st.i_base)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    got, bound = [], {}
    cl = None
    try:
        port = int(proc.stdout.readline())

        def on_config(cfg):
            bound['b'] = lay.bind(cfg)

        cl = PdcClient(ClientOptions(port=port, idcode=60000, data_timeout_s=30.0),
                       lambda f, c: got.append(bound['b'].blocks(f)), on_config)
        cl.start()
        end = time.monotonic() + 30
        while len(got) < n and time.monotonic() < end:
            time.sleep(0.02)
    finally:
        if cl is not None:
            cl.stop()
        os.killpg(proc.pid, 9)                   # pyPMU forks one process per client
        proc.wait(10)
    assert len(got) == n, (cl.stats(), proc.stderr.read()[-2000:])
    assert cl.header.text == 'pyPMU serving pmu3'
    assert cl.stats()['malformed'] == 0
    for k, (kk, t_s, blocks, absent) in enumerate(got):
        assert (kk, absent) == (k, []) and t_s == k * lay.h_s
        (bus, head, cur), = blocks
        th = -0.5 + 0.01 * k
        assert bus == 3
        assert head[0] == pytest.approx(1.0 + 0.001 * k, rel=1e-6)
        assert head[1] == pytest.approx(th, abs=1e-6)
        assert head[2] == pytest.approx(60 + (12 - k) / 1000, abs=1e-9)       # mHz from FNOM
        assert head[3] == pytest.approx((-25 + k) / 100, abs=1e-9)
        assert head[4] == 0
        assert cur == [('branch', (3, 7, '1'), pytest.approx(0.7 + 0.002 * k, rel=1e-6),
                        pytest.approx(th - 0.2, abs=1e-6)),
                       ('generator', (3,), pytest.approx(0.6 - 0.001 * k, rel=1e-6),
                        pytest.approx(th + 0.1, abs=1e-6))]


def test_pypmu_pdc_reads_our_server(pypmu):
    import importlib
    import time

    import numpy as np

    from tcsc_control.c37118.mapping import StreamLayout, data_format
    from tcsc_control.c37118.server import PmuServer, ServerOptions
    from tcsc_sim.events import Scenario
    from tcsc_sim.measurement.stream import PmuStream, frame_fields
    from tcsc_sim.simulator import make_simulator

    Pdc = importlib.import_module('synchrophasor.pdc').Pdc
    Pdc.logger.setLevel('WARNING')
    sim = make_simulator('four_machine', Scenario.from_options(fault_bus=3, fault_cycles=3.0, duration_s=1.0))
    s = sim.reset()
    stream = PmuStream(sim)
    # integer FREQ/DFREQ: pyPMU's decoder reads a float FREQ as a deviation from nominal
    lay = StreamLayout.from_case(sim.case, stream.placement, rate_fps=60, h_s=sim.h_s,
                                 fmt=data_format('float', 'polar', 'int'))
    cfg = lay.config()
    srv = PmuServer(cfg, ServerOptions(port=0), header='tcsc_wac for pyPMU')
    port = srv.start()[1]
    pdc = Pdc(pdc_id=1, pmu_ip='127.0.0.1', pmu_port=port)
    try:
        pdc.run()
        pdc.pmu_socket.settimeout(5.0)
        # (pyPMU 1.0.0a0 decodes the header text as str(bytes): "b'...'")
        assert pdc.get_header().get_header() in ('tcsc_wac for pyPMU', "b'tcsc_wac for pyPMU'")
        theirs = pdc.get_config()
        assert theirs.get_station_name() == ['pmu1', 'pmu2', 'pmu3', 'pmu4', 'pmu7'] or [
            x.rstrip() for x in theirs.get_station_name()] == ['pmu1', 'pmu2', 'pmu3', 'pmu4', 'pmu7']
        assert theirs.get_stream_id_code() == [1, 2, 3, 4, 7]
        assert theirs.get_data_rate() == 60
        pdc.start()
        end = time.monotonic() + 5
        while srv.streaming_clients() < 1 and time.monotonic() < end:
            time.sleep(0.01)
        sent, received = [], []
        for _ in range(20):
            frame, _ = lay.data_frame(s.t_s, [frame_fields(f) for f in stream.frames(s)], cfg)
            srv.publish(frame)
            sent.append(frame)
            # one frame in flight at a time: pyPMU's Pdc.get() assumes one frame per recv()
            received.append(pdc.get())
            s = sim.step(np.full(sim.n_tcsc, -0.05))
    finally:
        pdc.quit()
        srv.stop()
    assert srv.stats()['foreign_idcode'] >= 3             # pyPMU addresses commands to its own id
    for ours, theirs in zip(sent, received):
        assert isinstance(theirs, pypmu.DataFrame)
        m = theirs.get_measurements()
        assert m['pmu_id'] == 60000
        assert theirs.get_soc() == ours.time.soc and theirs.get_frasec()[0] == ours.time.fracsec
        for block, meas, p in zip(ours.pmus, m['measurements'], cfg.pmus):
            assert meas['stream_id'] == p.idcode and meas['stat'] == 'ok'
            for (mag, ang), ph in zip(meas['phasors'], block.phasors):
                assert mag == pytest.approx(ph.magnitude, rel=1e-6)
                assert ang == pytest.approx(ph.angle, abs=1e-6)
            assert meas['frequency'] == pytest.approx(block.frequency, abs=5e-4)     # 1 mHz steps
            assert meas['rocof'] == round(block.rocof * 100)                        # raw, x 100
