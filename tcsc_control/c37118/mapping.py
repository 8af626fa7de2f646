"""The package's ``grid/pmu_frames`` blocks <-> C37.118.2 configuration and data frames (ROS-free).

One PMU of the case placement is one PMU block of the C37.118.2 stream:

* station name (STN) = the PMU name (``pmu3``), IDCODE of the block = its bus number (or an
  explicit ``idcodes`` mapping); the stream IDCODE is its own parameter;
* phasors: first the positive-sequence bus voltage ``V BUS<b>`` (PHUNIT voltage), then one phasor
  per metered current in placement order, ``I GEN<g>`` or ``I <a>-<b>:<ckt>`` (PHUNIT current);
* FREQ / DFREQ = the topic's frequency (Hz) and ROCOF (Hz/s); STAT = the topic's STAT word;
  no analogs, no digitals; FNOM = the case frequency; DATA_RATE = the reporting rate.

The topic is per unit, C37.118.2 in volts and amperes: V = v_pu x base_kv 1e3 / sqrt(3)
(phase-to-neutral), I = i_pu x base_mva 1e6 / (sqrt(3) base_kv 1e3); ``base_kv`` is the bus's
``base_kv`` from the case, else the layout's default.  Angles are radians against the
synchronously rotating reference, as on the topic.

Time: SOC/FRACSEC = ``soc_epoch + t_s`` (``soc_epoch`` an integer UNIX second, the instant of
sample 0) at ``1 / time_base``.  Back from the wire the sample index is
``k = round((t - soc_epoch) / h)`` and ``t_s = k h``; a time stamp more than one TIME_BASE tick (at
least 1 us) away from a control-sample instant is refused (:class:`MappingError`).

A block the topic message does not carry is sent flagged "absent data" (STAT data error 2, NaN
float values or the 0x8000 integer pattern); a received block flagged absent, or with non-finite
values, is left out of the topic message (the estimator counts the PMU missing).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

from tcsc_control.c37118.frames import (MAX_TIME_BASE, NAME_SIZE, ConfigFrame, DataError,
                                        DataFormat, DataFrame, PhasorChannel, PhasorKind,
                                        PmuConfig, PmuData, PolarPhasor, Stat, Timestamp)

DEFAULT_STREAM_IDCODE = 60000
DEFAULT_SOC_EPOCH = 1_700_000_000          # 2023-11-14T22:13:20Z: the instant of sample 0
DEFAULT_TIME_BASE = 1_000_000
DEFAULT_BASE_KV = 230.0
DEFAULT_BASE_MVA = 100.0
#: Integer full scale (in per unit) of a voltage / current phasor: +-32767 counts map to this.
INT_FULL_SCALE_PU = {PhasorKind.VOLTAGE: 2.0, PhasorKind.CURRENT: 20.0}
FORMATS = {'float': (True, False), 'int': (False, False)}
_SQRT3 = math.sqrt(3.0)
_GEN = re.compile(r'^I GEN([1-9][0-9]*)$')
_BRANCH = re.compile(r'^I ([1-9][0-9]*)-([1-9][0-9]*):([A-Z0-9]+)$')
_ABSENT_INT16 = -0x8000
#: Float polar phasors, float FREQ/DFREQ: no quantization beyond IEEE 754 single precision.
DEFAULT_FORMAT = DataFormat(polar=True, phasor_float=True, analog_float=False, freq_float=True)


class MappingError(ValueError):
    """A topic message or a data frame that the layout cannot translate (message says why)."""


class ConfigMismatch(ValueError):
    """A remote configuration that does not match the case placement (message lists every
    mismatch and what was expected)."""


Block = tuple  # (bus, [V, angle, f, ROCOF, STAT], [(kind, key, magnitude, angle), ...])


def current_channel_name(kind: str, key: Sequence) -> str:
    """CHNAM of a metered current: ``I GEN3`` or ``I 3-7:1`` (ValueError if > 16 characters)."""
    if kind == 'generator':
        name = f'I GEN{int(key[0])}'
    elif kind == 'branch':
        a, b, c = key
        name = f'I {int(a)}-{int(b)}:{str(c).strip().upper()}'
    else:
        raise ValueError(f'unknown current kind {kind!r}')
    if len(name) > NAME_SIZE or not name.isascii():
        raise ValueError(f'current {kind} {tuple(key)}: channel name {name!r} does not fit the '
                         f'{NAME_SIZE}-character ASCII CHNAM')
    return name


def parse_current_channel(name: str) -> tuple[str, tuple]:
    """Inverse of :func:`current_channel_name` (case-insensitive); ValueError otherwise."""
    text = name.strip().upper()
    m = _GEN.match(text)
    if m:
        return 'generator', (int(m.group(1)),)
    m = _BRANCH.match(text)
    if m:
        a, b = int(m.group(1)), int(m.group(2))
        return 'branch', (min(a, b), max(a, b), m.group(3))
    raise ValueError(f'{name!r} is not a current channel name (I GEN<g> or I <a>-<b>:<ckt>)')


def voltage_channel_name(bus: int) -> str:
    return f'V BUS{int(bus)}'


def data_format(phasors: str = 'float', notation: str = 'polar', freq: str = 'float') -> DataFormat:
    """The FORMAT word from names: phasors float | int, notation polar | rectangular, FREQ/DFREQ
    float | int (ValueError naming the allowed values)."""
    for what, value, allowed in (('phasor format', phasors, ('float', 'int')),
                                 ('phasor notation', notation, ('polar', 'rectangular')),
                                 ('frequency format', freq, ('float', 'int'))):
        if value not in allowed:
            raise ValueError(f'{what} {value!r}: allowed {allowed}')
    return DataFormat(polar=notation == 'polar', phasor_float=phasors == 'float',
                      analog_float=False, freq_float=freq == 'float')


@dataclass(frozen=True)
class Station:
    """One PMU of the placement as a PMU block."""
    name: str
    bus: int
    idcode: int
    currents: tuple[tuple[str, tuple], ...]      # (kind, key) in phasor order after the voltage
    v_base: float                                # V per p.u. (phase-to-neutral)
    i_base: float                                # A per p.u.

    @property
    def channel_names(self) -> tuple[str, ...]:
        return (voltage_channel_name(self.bus),) + tuple(current_channel_name(k, key)
                                                         for k, key in self.currents)


def _fmt_time(t: Timestamp, time_base: int) -> str:
    return f'SOC {t.soc} FRACSEC {t.fracsec}/{time_base}'


@dataclass(frozen=True)
class StreamLayout:
    """The C37.118.2 stream of a case's PMU placement (see the module docstring)."""
    stations: tuple[Station, ...]
    idcode: int
    rate_fps: int
    h_s: float
    nominal_frequency: int
    format: DataFormat = DEFAULT_FORMAT
    soc_epoch: int = DEFAULT_SOC_EPOCH
    time_base: int = DEFAULT_TIME_BASE
    cfgcnt: int = 1

    @classmethod
    def from_case(cls, case, placement, *, rate_fps: float, h_s: float,
                  idcode: int = DEFAULT_STREAM_IDCODE, fmt: DataFormat = DEFAULT_FORMAT,
                  base_kv: float = DEFAULT_BASE_KV, base_mva: float = DEFAULT_BASE_MVA,
                  soc_epoch: int = DEFAULT_SOC_EPOCH, time_base: int = DEFAULT_TIME_BASE,
                  idcodes: Optional[Mapping[str, int]] = None, cfgcnt: int = 1) -> 'StreamLayout':
        """ValueError (what, and what is allowed) for a rate that is not a whole number of frames
        per second, a case frequency other than 50/60 Hz, names or IDCODEs that do not fit."""
        rate = float(rate_fps)
        if not (rate >= 1 and rate == round(rate) and rate <= 32767):
            raise ValueError(f'reporting rate {rate_fps!r} fps: C37.118.2 DATA_RATE needs a whole '
                             'number of frames per second in [1, 32767]')
        f = float(case.f_hz)
        if f not in (50.0, 60.0):
            raise ValueError(f'case {case.name!r}: f_hz {f} is not a C37.118.2 FNOM (50 or 60 Hz)')
        if not (base_kv > 0 and base_mva > 0 and math.isfinite(base_kv) and math.isfinite(base_mva)):
            raise ValueError(f'base_kv {base_kv!r} and base_mva {base_mva!r} must be positive')
        if not 1 <= int(time_base) <= MAX_TIME_BASE:
            raise ValueError(f'time_base {time_base!r} outside [1, {MAX_TIME_BASE}]')
        if isinstance(soc_epoch, bool) or not 0 <= int(soc_epoch) <= 0xFFFFFFFF or soc_epoch != int(soc_epoch):
            raise ValueError(f'soc_epoch {soc_epoch!r}: a whole UNIX second in [0, 2**32)')
        kv_of = {b.number: float(getattr(b, 'base_kv', 0.0) or 0.0) for b in case.buses}
        idcodes = dict(idcodes or {})
        unknown = sorted(set(idcodes) - {p.name for p in placement.pmus})
        if unknown:
            raise ValueError(f'IDCODEs given for {unknown}, not PMUs of the placement '
                             f'{[p.name for p in placement.pmus]}')
        stations = []
        for p in placement.pmus:
            if len(p.name) > NAME_SIZE or not p.name.isascii():
                raise ValueError(f'PMU name {p.name!r} does not fit the {NAME_SIZE}-character ASCII STN')
            pid = int(idcodes.get(p.name, p.bus))
            if not 1 <= pid <= 0xFFFE:
                raise ValueError(f'{p.name}: IDCODE {pid} outside [1, 65534] (give idcodes)')
            kv = kv_of.get(p.bus) or float(base_kv)
            v_base = kv * 1e3 / _SQRT3
            currents = tuple(('branch', tuple(k)) for k in p.branches) + tuple(
                ('generator', (g,)) for g in p.generators)
            st = Station(p.name, int(p.bus), pid, currents, v_base,
                         float(base_mva) * 1e6 / (_SQRT3 * kv * 1e3))
            st.channel_names       # noqa: B018 - raises for a name that does not fit
            stations.append(st)
        ids = [s.idcode for s in stations]
        if len(set(ids)) != len(ids):
            raise ValueError(f'PMU IDCODEs must be unique, got {ids}')
        return cls(tuple(stations), int(idcode), int(rate), float(h_s), int(f), fmt, int(soc_epoch),
                   int(time_base), cfgcnt)

    def __post_init__(self) -> None:
        if not 1 <= self.idcode <= 0xFFFE:
            raise ValueError(f'stream IDCODE {self.idcode} outside [1, 65534]')
        if not self.stations:
            raise ValueError('a C37.118.2 stream needs at least one PMU')

    # ---------------------------------------------------------------------- server side
    @property
    def by_bus(self) -> dict[int, Station]:
        return {s.bus: s for s in self.stations}

    def config(self, t_s: float = 0.0) -> ConfigFrame:
        """The CFG-2 of the stream, time-stamped ``t_s`` (s after sample 0)."""
        pmus = []
        for s in self.stations:
            names = s.channel_names
            chans = [PhasorChannel(names[0], PhasorKind.VOLTAGE, PhasorChannel.scale_for(
                INT_FULL_SCALE_PU[PhasorKind.VOLTAGE] * s.v_base))]
            chans += [PhasorChannel(n, PhasorKind.CURRENT, PhasorChannel.scale_for(
                INT_FULL_SCALE_PU[PhasorKind.CURRENT] * s.i_base)) for n in names[1:]]
            pmus.append(PmuConfig(s.name, s.idcode, tuple(chans), (), (), self.format,
                                  self.nominal_frequency, self.cfgcnt))
        return ConfigFrame(self.idcode, self.timestamp(t_s), self.time_base, tuple(pmus),
                           self.rate_fps)

    def timestamp(self, t_s: float) -> Timestamp:
        """SOC/FRACSEC of ``soc_epoch + t_s`` (MappingError for a negative or non-finite time)."""
        if not math.isfinite(t_s) or t_s < 0:
            raise MappingError(f't_s {t_s!r}: a finite time >= 0 expected')
        whole = math.floor(t_s)
        ts = Timestamp.from_seconds(t_s - whole, self.time_base)
        soc = self.soc_epoch + whole + ts.soc
        if soc > 0xFFFFFFFF:
            raise MappingError(f't_s {t_s!r} beyond the 32-bit SOC after soc_epoch {self.soc_epoch}')
        return Timestamp(soc, ts.fracsec)

    def _absent(self, s: Station, cfg: PmuConfig) -> PmuData:
        stat = Stat(data_error=DataError.TEST_MODE)
        n = len(cfg.phasors)
        if self.format.phasor_float:
            ph = (PolarPhasor(math.nan, math.nan),) * n
        else:
            ph = tuple(PolarPhasor(0x8000 * c.unit_per_bit, _ABSENT_INT16 * 1e-4) for c in cfg.phasors)
        if self.format.freq_float:
            f, rocof = math.nan, math.nan
        else:
            f, rocof = self.nominal_frequency + _ABSENT_INT16 / 1000, _ABSENT_INT16 / 100
        return PmuData(stat, ph, f, rocof)

    def data_frame(self, t_s: float, blocks: Sequence[Block],
                   config: Optional[ConfigFrame] = None) -> tuple[DataFrame, list[int]]:
        """(data frame, buses of ``blocks`` this layout has no PMU for) of one topic message.

        MappingError for a block whose currents differ from its PMU's channels or whose values
        are not finite."""
        cfg = config or self.config()
        got: dict[int, Block] = {}
        unknown = []
        for b in blocks:
            bus = int(b[0])
            if bus in self.by_bus:
                got[bus] = b
            else:
                unknown.append(bus)
        out = []
        for s, pc in zip(self.stations, cfg.pmus):
            b = got.get(s.bus)
            if b is None:
                out.append(self._absent(s, pc))
                continue
            _, head, currents = b
            v, ang, f, rocof, stat = (float(x) for x in head)
            by_key = {(k, tuple(key)): (float(m), float(a)) for k, key, m, a in currents}
            if len(by_key) != len(currents) or set(by_key) != set(s.currents):
                raise MappingError(f'{s.name} (bus {s.bus}): currents '
                                   f'{[(k, tuple(key)) for k, key, _, _ in currents]}, the stream '
                                   f'layout has {list(s.currents)}')
            cur = [by_key[c] for c in s.currents]
            vals = [v, ang, f, rocof] + [x for c in cur for x in c]
            if not all(math.isfinite(x) for x in vals):
                raise MappingError(f'{s.name} (bus {s.bus}): non-finite value in {vals}')
            if not (0 <= stat <= 0xFFFF and stat == int(stat)):
                raise MappingError(f'{s.name}: STAT {stat!r} is not a 16-bit word')
            ph = [PolarPhasor(v * s.v_base, ang)]
            ph += [PolarPhasor(m * s.i_base, a) for m, a in cur]
            out.append(PmuData(Stat.from_word(int(stat)), tuple(ph), f, rocof))
        return DataFrame(self.idcode, self.timestamp(t_s), tuple(out)), unknown

    # ---------------------------------------------------------------------- client side
    def sample_of(self, time: Timestamp, time_base: int, soc_epoch: Optional[int] = None) -> tuple[int, float]:
        """(k, t_s = k h) of a received time stamp; MappingError when it is not within one tick
        (at least 1 us) of a control-sample instant at or after ``soc_epoch``."""
        epoch = self.soc_epoch if soc_epoch is None else soc_epoch
        rel = (time.soc - epoch) + time.fracsec / time_base
        k = round(rel / self.h_s)
        tol = max(1.0 / time_base, 1e-6)
        if k < 0 or abs(rel - k * self.h_s) > tol:
            raise MappingError(f'time stamp {_fmt_time(time, time_base)} is {rel:.9f} s after '
                               f'soc_epoch {epoch}: not a control-sample instant (h = {self.h_s:g} s, '
                               f'tolerance {tol:g} s)')
        return int(k), k * self.h_s

    def bind(self, remote: ConfigFrame, station_map: Optional[Mapping[str, str]] = None,
             match_by: str = 'name') -> 'Binding':
        """Map the PMU blocks of a received CFG-2 onto the placement's PMUs.

        ``station_map``: {remote station name or IDCODE (as text): case PMU name}; PMUs it does
        not name are matched by ``match_by`` = ``name`` (station name = PMU name, ignoring case) or
        ``idcode`` (block IDCODE = the layout's IDCODE of the PMU).  ConfigMismatch, listing every
        problem, for a PMU without a block, a missing channel, a channel of the wrong kind, another
        FNOM or DATA_RATE; remote blocks mapped to no PMU are reported in ``Binding.ignored``."""
        if match_by not in ('name', 'idcode'):
            raise ValueError(f"match_by {match_by!r}: allowed ('name', 'idcode')")
        by_name = {s.name.lower(): s for s in self.stations}
        smap = {str(k).strip().lower(): v for k, v in (station_map or {}).items()}
        bad_targets = sorted({v for v in smap.values() if v.lower() not in by_name})
        problems = []
        if bad_targets:
            problems.append(f'station_map names {bad_targets}, not PMUs of the placement '
                            f'{[s.name for s in self.stations]}')
        if remote.data_rate != self.rate_fps:
            problems.append(f'DATA_RATE {remote.data_rate}, the case expects {self.rate_fps} frames/s')
        chosen: dict[str, int] = {}
        ignored = []
        for i, p in enumerate(remote.pmus):
            target = smap.get(p.station_name.strip().lower()) or smap.get(str(p.idcode))
            if target is None:
                if match_by == 'name':
                    target = p.station_name.strip() if p.station_name.strip().lower() in by_name else None
                else:
                    target = next((s.name for s in self.stations if s.idcode == p.idcode), None)
            if target is None or target.lower() not in by_name:
                ignored.append(f'{p.station_name!r} (IDCODE {p.idcode})')
                continue
            st = by_name[target.lower()]
            if st.name in chosen:
                problems.append(f'{st.name}: two remote blocks map to it ({chosen[st.name]} and {i})')
                continue
            chosen[st.name] = i
        slots = []
        for s in self.stations:
            i = chosen.get(s.name)
            if i is None:
                problems.append(f'{s.name} (bus {s.bus}, IDCODE {s.idcode}): no PMU block of the '
                                f'remote stream maps to it (match_by {match_by!r})')
                continue
            p = remote.pmus[i]
            where = f'{s.name} <- block {i} {p.station_name!r} (IDCODE {p.idcode})'
            if p.nominal_frequency != self.nominal_frequency:
                problems.append(f'{where}: FNOM {p.nominal_frequency} Hz, the case {self.nominal_frequency} Hz')
            names = [c.name.strip().upper() for c in p.phasors]
            idx = []
            for j, (want, kind) in enumerate(zip(s.channel_names, [PhasorKind.VOLTAGE] + [
                    PhasorKind.CURRENT] * len(s.currents))):
                if want.upper() not in names:
                    problems.append(f'{where}: no phasor {want!r} (has {names})')
                    continue
                pos = names.index(want.upper())
                if p.phasors[pos].kind != kind:
                    problems.append(f'{where}: phasor {want!r} is a '
                                    f'{PhasorKind(p.phasors[pos].kind).name.lower()}, expected '
                                    f'{kind.name.lower()}')
                idx.append(pos)
            slots.append((s, i, tuple(idx)))
        if problems:
            raise ConfigMismatch(f'remote configuration (stream IDCODE {remote.idcode}, '
                                 f'{len(remote.pmus)} PMU blocks) does not match the case: '
                                 + '; '.join(problems))
        return Binding(self, remote, tuple(slots), tuple(ignored))


def _wrap_angle(a: float) -> float:
    """An angle in [-pi, pi] (float32 of pi is slightly above pi)."""
    a = math.remainder(a, 2 * math.pi)
    return min(math.pi, max(-math.pi, a))


@dataclass(frozen=True)
class Binding:
    """A remote CFG-2 mapped onto the layout: per PMU (station, remote block index, phasor
    indices: voltage first, then the currents in layout order)."""
    layout: StreamLayout
    config: ConfigFrame
    slots: tuple[tuple[Station, int, tuple[int, ...]], ...]
    ignored: tuple[str, ...] = ()

    def blocks(self, frame: DataFrame, soc_epoch: Optional[int] = None) -> tuple[int, float, list, list[str]]:
        """(k, t_s, topic blocks, PMU names left out as absent or non-finite) of a data frame of
        the bound stream (MappingError: not a control-sample instant)."""
        k, t_s = self.layout.sample_of(frame.time, self.config.time_base, soc_epoch)
        out, absent = [], []
        for s, i, idx in self.slots:
            d = frame.pmus[i]
            if d.stat.data_error == DataError.TEST_MODE:
                absent.append(s.name)
                continue
            ph = [d.phasors[j] for j in idx]
            mags = [ph[0].magnitude / s.v_base] + [x.magnitude / s.i_base for x in ph[1:]]
            angs = [_wrap_angle(x.angle) for x in ph]
            vals = mags + angs + [d.frequency, d.rocof]
            if not all(math.isfinite(x) for x in vals) or d.frequency <= 0:
                absent.append(s.name)
                continue
            head = [mags[0], angs[0], float(d.frequency), float(d.rocof), float(d.stat.word)]
            cur = [(kind, key, mags[n + 1], angs[n + 1]) for n, (kind, key) in enumerate(s.currents)]
            out.append((s.bus, head, cur))
        return k, t_s, out, absent
