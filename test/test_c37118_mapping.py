"""grid/pmu_frames blocks <-> C37.118.2 frames (tcsc_control.c37118.mapping), no sockets, no ROS."""
from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from tcsc_control.c37118 import (DataError, DataFormat, PhasorChannel, PhasorKind, PmuConfig,
                                 Timestamp, decode, encode_config, encode_data)
from tcsc_control.c37118.frames import ConfigFrame
from tcsc_control.c37118.mapping import (DEFAULT_SOC_EPOCH, ConfigMismatch, MappingError,
                                         StreamLayout, current_channel_name, data_format,
                                         parse_current_channel)
from tcsc_sim.events import Scenario
from tcsc_sim.measurement.stream import PmuStream, frame_fields, placement_from_options
from tcsc_sim.simulator import make_simulator


@pytest.fixture(scope='module')
def run():
    """Frames of the first 40 samples of gen3_3c (fault on at 0, so the values move)."""
    sim = make_simulator('four_machine', Scenario.from_options(fault_bus=3, fault_cycles=3.0,
                                                               duration_s=1.0))
    s = sim.reset()
    stream = PmuStream(sim)
    out = []
    for _ in range(40):
        out.append((s.k, s.t_s, [frame_fields(f) for f in stream.frames(s)]))
        s = sim.step(np.full(len(sim.case.tcscs), 0.05))
    return sim, stream.placement, out


def layout(sim, placement, **kw):
    return StreamLayout.from_case(sim.case, placement, rate_fps=60, h_s=sim.h_s, **kw)


def test_layout_of_the_four_machine_case(run):
    sim, pl, _ = run
    lay = layout(sim, pl)
    cfg = decode(encode_config(lay.config()))
    assert cfg.idcode == 60000 and cfg.data_rate == 60 and cfg.time_base == 1_000_000
    assert [p.station_name for p in cfg.pmus] == ['pmu1', 'pmu2', 'pmu3', 'pmu4', 'pmu7']
    assert [p.idcode for p in cfg.pmus] == [1, 2, 3, 4, 7]
    p3 = cfg.pmus[2]
    assert [c.name for c in p3.phasors] == ['V BUS3', 'I 3-7:1', 'I GEN3']
    assert [c.kind for c in p3.phasors] == [PhasorKind.VOLTAGE, PhasorKind.CURRENT, PhasorKind.CURRENT]
    assert p3.nominal_frequency == 60 and p3.format == DataFormat(True, True, False, True)
    assert (cfg.time.soc, cfg.time.fracsec) == (DEFAULT_SOC_EPOCH, 0)


@pytest.mark.parametrize('fmt', ['float', 'int-polar', 'int-rect'])
def test_blocks_round_trip_through_data_frames(run, fmt):
    sim, pl, frames = run
    df = {'float': data_format(), 'int-polar': data_format('int', 'polar', 'int'),
          'int-rect': data_format('int', 'rectangular', 'float')}[fmt]
    lay = layout(sim, pl, fmt=df)
    cfg = lay.config()
    binding = lay.bind(decode(encode_config(cfg)))
    for k, t_s, blocks in frames:
        frame, unknown = lay.data_frame(t_s, blocks)
        assert unknown == []
        k2, t2, back, absent = binding.blocks(decode(encode_data(frame, cfg), cfg))
        assert (k2, absent) == (k, []) and t2 == k * sim.h_s
        assert abs(t2 - t_s) < 1e-12
        assert [b[0] for b in back] == [b[0] for b in sorted(blocks)]
        for (bus, head, cur), (_, head2, cur2) in zip(sorted(blocks), back):
            st = lay.by_bus[bus]
            if fmt == 'float':      # IEEE single precision
                assert head2[:4] == pytest.approx(head[:4], rel=1e-6, abs=1e-6)
            else:                   # PHUNIT counts, 1e-4 rad, 1 mHz, 0.01 Hz/s
                upb = PhasorChannel.scale_for(2.0 * st.v_base) * 1e-5 / st.v_base
                assert abs(head2[0] - head[0]) <= upb * (0.5 if fmt == 'int-polar' else 1.0)
                assert abs(head2[1] - head[1]) <= (5e-5 if fmt == 'int-polar' else 1e-3)
            assert head2[4] == head[4]
            got = {(kind, key): (m, a) for kind, key, m, a in cur2}
            i_upb = PhasorChannel.scale_for(20.0 * st.i_base) * 1e-5 / st.i_base
            for kind, key, m, a in cur:
                m2, a2 = got[(kind, tuple(key))]
                da = abs(math.remainder(a2 - a, 2 * math.pi))
                if fmt == 'float':
                    assert m2 == pytest.approx(m, rel=1e-6, abs=1e-9) and da <= 1e-6
                elif fmt == 'int-polar':
                    assert abs(m2 - m) <= i_upb * 0.5 and da <= 5e-5
                else:              # each rectangular component within half a count
                    assert abs(cmath.rect(m2, a2) - cmath.rect(m, a)) <= i_upb * 0.71


def test_absent_pmu_is_flagged_and_left_out(run):
    sim, pl, frames = run
    lay = layout(sim, pl)
    cfg = lay.config()
    k, t_s, blocks = frames[3]
    frame, _ = lay.data_frame(t_s, [b for b in blocks if b[0] != 4] + [(99, blocks[0][1], [])])
    assert frame.pmus[3].stat.data_error == DataError.TEST_MODE
    decoded = decode(encode_data(frame, cfg), cfg)
    assert math.isnan(decoded.pmus[3].phasors[0].magnitude)
    k2, _, back, absent = lay.bind(cfg).blocks(decoded)
    assert k2 == k and absent == ['pmu4'] and 4 not in [b[0] for b in back]
    # and the unknown bus was reported, not sent
    assert lay.data_frame(t_s, [(99, blocks[0][1], [])])[1] == [99]


def test_bad_topic_blocks_are_refused(run):
    sim, pl, frames = run
    lay = layout(sim, pl)
    _, t_s, blocks = frames[0]
    bus, head, cur = blocks[2]
    with pytest.raises(MappingError, match='currents'):
        lay.data_frame(t_s, [(bus, head, cur[:1])])
    with pytest.raises(MappingError, match='non-finite'):
        lay.data_frame(t_s, [(bus, [math.nan] + head[1:], cur)])
    with pytest.raises(MappingError, match='t_s'):
        lay.data_frame(-1.0, blocks)


def test_time_stamps_off_the_sample_grid_are_refused(run):
    sim, pl, _ = run
    lay = layout(sim, pl)
    assert lay.sample_of(Timestamp(DEFAULT_SOC_EPOCH + 2, 16_667), 1_000_000) == (121, 121 * sim.h_s)
    with pytest.raises(MappingError, match='not a control-sample instant'):
        lay.sample_of(Timestamp(DEFAULT_SOC_EPOCH + 2, 8_000), 1_000_000)
    with pytest.raises(MappingError):
        lay.sample_of(Timestamp(DEFAULT_SOC_EPOCH - 1, 0), 1_000_000)


def _with(cfg: ConfigFrame, i: int, **changes) -> ConfigFrame:
    pmus = list(cfg.pmus)
    pmus[i] = PmuConfig(**{**pmus[i].__dict__, **changes})
    return ConfigFrame(**{**cfg.__dict__, 'pmus': tuple(pmus)})


def test_bind_refuses_a_configuration_that_does_not_match_the_case(run):
    sim, pl, _ = run
    lay = layout(sim, pl)
    cfg = lay.config()
    p3 = cfg.pmus[2]
    cases = [
        (ConfigFrame(**{**cfg.__dict__, 'data_rate': 30}), 'DATA_RATE 30, the case expects 60'),
        (ConfigFrame(**{**cfg.__dict__, 'pmus': cfg.pmus[:4]}), 'pmu7 (bus 7, IDCODE 7): no PMU block'),
        (_with(cfg, 2, phasors=p3.phasors[:2]), "pmu3 <- block 2 'pmu3' (IDCODE 3): no phasor 'I GEN3'"),
        (_with(cfg, 2, phasors=(PhasorChannel('V BUS3', PhasorKind.CURRENT, 1),) + p3.phasors[1:]),
         "phasor 'V BUS3' is a current, expected voltage"),
        (_with(cfg, 2, nominal_frequency=50), 'FNOM 50 Hz, the case 60 Hz'),
    ]
    for bad, text in cases:
        with pytest.raises(ConfigMismatch) as e:
            lay.bind(bad)
        assert text in str(e.value), str(e.value)
        assert 'does not match the case' in str(e.value)


def test_bind_by_station_map_and_by_idcode(run):
    sim, pl, frames = run
    lay = layout(sim, pl)
    cfg = lay.config()
    renamed = ConfigFrame(**{**cfg.__dict__, 'pmus': tuple(
        PmuConfig(**{**p.__dict__, 'station_name': f'SUB {p.idcode}'}) for p in cfg.pmus)})
    with pytest.raises(ConfigMismatch, match='no PMU block'):
        lay.bind(renamed)                                   # names no longer match
    assert [s[1] for s in lay.bind(renamed, match_by='idcode').slots] == [0, 1, 2, 3, 4]
    smap = {f'SUB {p.idcode}': p.station_name for p in cfg.pmus}
    b = lay.bind(renamed, station_map=smap)
    assert [s[0].name for s in b.slots] == ['pmu1', 'pmu2', 'pmu3', 'pmu4', 'pmu7']
    with pytest.raises(ConfigMismatch, match="station_map names \\['pmu9'\\]"):
        lay.bind(renamed, station_map={'SUB 1': 'pmu9'})
    # extra remote blocks are ignored and reported; a smaller placement binds a bigger stream
    small = layout(sim, placement_from_options(sim.case, 'terminals'))
    b = small.bind(cfg)
    assert b.ignored == ("'pmu7' (IDCODE 7)",)
    k, t_s, blocks = frames[2]
    frame, _ = lay.data_frame(t_s, blocks)
    _, _, back, _ = b.blocks(decode(encode_data(frame, cfg), cfg))
    assert [x[0] for x in back] == [1, 2, 3, 4]
    assert [len(x[2]) for x in back] == [1, 1, 1, 1]      # gen currents only (terminal placement)


def test_layout_parameters_are_checked(run):
    sim, pl, _ = run
    for kw, text in [({'rate_fps': 7.5}, 'whole number of frames per second'),
                     ({'base_kv': 0.0}, 'must be positive'),
                     ({'soc_epoch': -1}, 'soc_epoch'),
                     ({'idcodes': {'pmu1': 70000}}, 'IDCODE 70000'),
                     ({'idcodes': {'pmu1': 2}}, 'unique'),
                     ({'idcodes': {'nope': 2}}, "not PMUs of the placement")]:
        args = {'rate_fps': 60, 'h_s': sim.h_s, **kw}
        with pytest.raises(ValueError, match=text):
            StreamLayout.from_case(sim.case, pl, **args)
    with pytest.raises(ValueError, match='phasor format'):
        data_format('double')


def test_channel_names():
    assert current_channel_name('generator', (12,)) == 'I GEN12'
    assert current_channel_name('branch', (3, 7, '1')) == 'I 3-7:1'
    assert parse_current_channel(' i 7-3:1 ') == ('branch', (3, 7, '1'))
    assert parse_current_channel('I GEN4') == ('generator', (4,))
    with pytest.raises(ValueError, match='16-character'):
        current_channel_name('branch', (12345, 12346, 'ABC'))
    with pytest.raises(ValueError, match='not a current channel'):
        parse_current_channel('VA')


def test_float32_pi_comes_back_inside_the_topic_range(run):
    sim, pl, frames = run
    lay = layout(sim, pl)
    cfg = lay.config()
    k, t_s, blocks = frames[0]
    bus, head, cur = blocks[0]
    edge = [(bus, [head[0], math.pi, *head[2:]], [(kd, key, m, -math.pi) for kd, key, m, _ in cur])]
    frame, _ = lay.data_frame(t_s, edge)
    _, _, back, _ = lay.bind(cfg).blocks(decode(encode_data(frame, cfg), cfg))
    assert abs(back[0][1][1]) <= math.pi and all(abs(c[3]) <= math.pi for c in back[0][2])


def test_30_fps_stream_keeps_the_sample_index(run):
    sim, pl, frames = run
    lay = StreamLayout.from_case(sim.case, pl, rate_fps=30, h_s=sim.h_s)
    cfg = lay.config()
    assert cfg.data_rate == 30
    b = lay.bind(decode(encode_config(cfg)))
    for k, t_s, blocks in frames[::2]:                 # the 30 fps reporting instants
        frame, _ = lay.data_frame(t_s, blocks, cfg)
        assert b.blocks(decode(encode_data(frame, cfg), cfg))[:2] == (k, k * sim.h_s)
    with pytest.raises(ConfigMismatch, match='DATA_RATE 30, the case expects 60'):
        layout(sim, pl).bind(cfg)
