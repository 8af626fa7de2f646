"""PMU frames as a stream (the simulator node's side of ``grid/pmu_frames``), ROS-free.

* :func:`placement_from_options`: the placement a node's parameters describe (``''``/``default``,
  ``terminals``, ``tcsc``, a YAML/JSON file or inline text of the ``{'pmus': [...]}`` form), minus
  the PMUs named in ``drop``; on the wire a PMU is numbered by its bus, so one PMU per bus.
* :class:`PmuStream`: the frames of each control sample from a :class:`~tcsc_sim.measurement.pmu.PmuModel`
  (cached per sample index, so a re-emitted sample carries the very same frames and the error
  draws stay a function of the seed and the frame order), with counters.
* :func:`frame_fields` / :func:`frame_from_fields`: a frame as the plain fields of one
  ``grid/pmu_frames`` block (bus; V, angle, f, ROCOF, STAT; channels (kind, key, magnitude, angle))
  and back — the node translates these to and from ``msg_defs`` (this module does not import it).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from tcsc_sim.measurement.pmu import (CurrentPhasor, PmuFrame, PmuModel, PmuPlacement,
                                      default_placement, tcsc_placement, terminal_placement)
from tcsc_sim.sample import Sample

#: STAT bits (C37.118.2): bit 15 data invalid, bit 13 not in sync.
STAT_INVALID = 1 << 15
STAT_UNSYNC = 1 << 13
PLACEMENTS = ('default', 'terminals', 'tcsc')


def placement_from_options(case, placement: str = '', drop: Sequence[str] = ()) -> PmuPlacement:
    """The placement named or given by ``placement`` (module doc) without the PMUs in ``drop``.

    ValueError for an unknown name, an unreadable file, a PMU the case does not have, a name in
    ``drop`` that is not a PMU of the placement, two PMUs at one bus, or an empty result."""
    text = (placement or '').strip()
    if text in ('', 'default'):
        pl = default_placement(case)
    elif text == 'terminals':
        pl = terminal_placement(case)
    elif text == 'tcsc':
        pl = tcsc_placement(case)
    else:
        path = Path(text)
        if path.suffix.lower() in ('.yaml', '.yml', '.json') or path.is_file():
            try:
                text = path.read_text()
            except OSError as exc:
                raise ValueError(f'PMU placement file {str(path)!r}: {exc}') from None
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f'PMU placement {placement!r} is neither one of {PLACEMENTS} nor '
                             f'valid YAML/JSON: {exc}') from None
        if not isinstance(data, (dict, list)):
            raise ValueError(f'PMU placement {placement!r}: expected one of {PLACEMENTS}, a file or '
                             "{'pmus': [{bus, branches, generators}, ...]}")
        try:
            pl = PmuPlacement.from_dict(data, case)
        except (KeyError, TypeError) as exc:
            raise ValueError(f'PMU placement {placement!r}: {exc!r}') from None
    drop = [d for d in (x.strip() for x in drop) if d]
    unknown = sorted(set(drop) - set(pl.names))
    if unknown:
        raise ValueError(f'pmu_drop names {unknown}, not PMUs of the placement {list(pl.names)}')
    pl = pl.without(*drop)
    if not pl.pmus:
        raise ValueError('the PMU placement is empty')
    buses = [p.bus for p in pl.pmus]
    if len(set(buses)) != len(buses):
        raise ValueError(f'one PMU per bus on grid/pmu_frames (its item number is the bus), got {buses}')
    return pl


def placement_to_json(pl: PmuPlacement) -> str:
    return json.dumps(pl.to_dict())


# ------------------------------------------------------------------------------ wire fields
def stat_word(frame: PmuFrame) -> int:
    return (0 if frame.data_valid else STAT_INVALID) | (0 if frame.sync else STAT_UNSYNC)


def frame_fields(frame: PmuFrame) -> tuple[int, list[float], list[tuple[str, tuple, float, float]]]:
    """(bus, [V, angle, f, ROCOF, STAT], [(kind, key, magnitude, angle), ...]) of one frame."""
    return (frame.bus, [frame.v_pu, frame.v_angle_rad, frame.freq_hz, frame.rocof_hz_s,
                        float(stat_word(frame))],
            [(c.kind, tuple(c.key), c.magnitude_pu, c.angle_rad) for c in frame.currents])


def frame_from_fields(name: str, bus: int, t_s: float, seq: int, head: Sequence[float],
                      currents: Sequence[tuple[str, tuple, float, float]]) -> PmuFrame:
    """The PmuFrame of one decoded block (STAT bits 15 and 13 → data_valid, sync)."""
    v, ang, f, rocof, stat = (float(x) for x in head)
    st = int(stat)
    return PmuFrame(name, int(bus), float(t_s), int(seq), v, ang, f, rocof,
                    tuple(CurrentPhasor(k, tuple(key), float(m), float(a)) for k, key, m, a in currents),
                    data_valid=not st & STAT_INVALID, sync=not st & STAT_UNSYNC)


def reporting_decimation(h_s: float, rate_fps: float | None) -> int:
    """Control samples per frame for ``rate_fps`` (None or 0: every sample); ValueError unless the
    reporting instants are control samples (PmuModel's rule)."""
    f_ctrl = 1.0 / float(h_s)
    rate = f_ctrl if not rate_fps else float(rate_fps)
    m = round(f_ctrl / rate) if rate > 0 else 0
    if m < 1 or abs(m * rate * float(h_s) - 1.0) > 1e-9:
        allowed = [round(f_ctrl / j, 6) for j in range(1, 13) if f_ctrl / j >= 1.0]
        raise ValueError(f'reporting rate {rate_fps!r} fps: the reporting instants must be control '
                         f'samples (h = {float(h_s):.6g} s); allowed: {allowed}')
    return int(m)


class PmuStream:
    """Frames of each control sample of ``sim`` (call :meth:`frames` right after the plant produced
    the sample). ``rate_fps`` None or 0: one frame per control sample."""

    def __init__(self, sim, placement: PmuPlacement | None = None, *, rate_fps: float | None = None,
                 pmu_class: str = 'none', seed: int = 0) -> None:
        rate = None if not rate_fps else float(rate_fps)
        self.model = PmuModel(sim, placement, rate_fps=rate, pmu_class=pmu_class, seed=seed)
        self.placement = self.model.placement
        self.rate_fps = self.model.rate_fps
        self.pmu_class = pmu_class
        self.seed = int(seed)
        self._k: int | None = None
        self._frames: list[PmuFrame] = []
        self.published = 0          # frame sets handed out (re-emissions included)
        self.frames_out = 0

    def frames(self, sample: Sample) -> list[PmuFrame]:
        if sample.k == 0 and self._k not in (None, 0):
            self.model.reset()      # a new run of the plant
        if sample.k != self._k:
            self._k = sample.k
            self._frames = self.model.frames(sample)
        if self._frames:
            self.published += 1
            self.frames_out += len(self._frames)
        return self._frames

    def counters(self) -> dict[str, Any]:
        return {'pmu_frame_sets': self.published, 'pmu_frames': self.frames_out,
                'pmu_rate_fps': self.rate_fps, 'pmu_class': self.pmu_class,
                'pmus': ','.join(self.placement.names)}


def pmu_unsupported(sim) -> str:
    """Why ``sim`` cannot give PMU frames ('' when it can): PmuModel needs the classical
    multimachine plant with its full network (transconductances)."""
    missing = [a for a in ('state', 'E', 'M', 'D', 'Pm0', 'op', 'omega_b') if not hasattr(sim, a)]
    if missing or not hasattr(getattr(sim, 'case', None), 'tcscs'):
        return f'{type(sim).__name__} has no full network model for PMU frames'
    if not getattr(sim, 'transconductances', True):
        return 'the G = 0 design-model plant has no full-network counterpart'
    return ''
