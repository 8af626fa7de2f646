"""``tcsc_study screen``: contingency screening — the CCT (or the verdict) of every fault location, post-fault topology and controller, weakest first.

For each fault bus (``--faults gen-terminals | all-buses | B1,B2,...``), each post-fault topology
(``--trip none | adjacent | F-T[:CKT],...``: no line switching, each line at the fault bus opened at
clearing, or the lines given) and each controller of the registry (``--controllers``), one task:

* ``--metric cct``: the critical clearing time of a bolted three-phase fault applied at t = 0 and
  cleared with that trip (tcsc_sim.routines.cct.critical_clearing_time: bisection over
  [0, ``--t-max``] to ``--tolerance``; a run is stable if it stays in the case's region Omega_x for
  ``--duration`` s). ``cct_s`` null: unstable even for the shortest fault; ``bracket_hit`` 'upper':
  still stable at ``--t-max`` (the CCT is at least that).
* ``--metric verdict``: one run with the fault cleared after ``--cycles`` cycles (of the case's
  frequency): stable or not, when synchronism was lost, the peak relative-angle excursion.

Rows are ranked weakest first (cct: unstable-at-zero, then ascending CCT; verdict: losses of
synchronism by time, then stable runs by decreasing excursion); rows whose task raised carry the
error and come last. The tasks run on the engine (tcsc_control.study.engine): by default a local
Dask cluster with one worker process per core, ``--workers 0`` serially, ``--scheduler`` an existing
cluster (docs/screening.md). ``--csv`` / ``--jsonl`` files are written as tasks complete; a rerun
with the same file skips the rows it already holds (resume) and finally rewrites it ranked.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import os
import sys
import time
from typing import Any, Iterable, Sequence

from tcsc_control.study.cli import add_study
from tcsc_control.study.engine import (Engine, EngineError, Outcome, Progress, add_engine_arguments,
                                       engine_from_args)

DEFAULT_CONTROLLERS = 'none,lqr,coordinated'
#: rough relative cost of one task per controller (long tasks are scheduled first)
_COST = {'none': 1.0, 'lqr': 6.0, 'lyapunov_damping': 3.0, 'smib_lqr': 3.0}
#: the columns of a row (CSV header order; JSON lines use the same keys)
FIELDS = ('rank', 'task_id', 'case', 'fault_bus', 'trip', 'controller', 'metric', 'tolerance_s',
          'cycles', 'cct_s', 'cct_cycles', 'bracket_hit', 'evaluations', 'stable',
          'lost_synchronism_at_s', 'peak_deg', 'error')
_INT = {'rank', 'fault_bus', 'evaluations'}
_FLOAT = {'tolerance_s', 'cycles', 'cct_s', 'cct_cycles', 'lost_synchronism_at_s', 'peak_deg'}
_BOOL = {'stable'}


class ScreenError(ValueError):
    """A screen option is invalid, or an output file belongs to another screen."""


# ------------------------------------------------------------------------------ the plan
def _case_label(case_arg: str) -> tuple[str, Any]:
    """(label used in rows and task ids, what the tasks get: a built-in name or a case object).

    A case given by path (YAML, or the YAML ``--raw/--dyr`` write) is loaded here, once, and sent
    to the workers as the case object; its label is its name and a hash of its content, so that a
    resumed screen recognizes its rows wherever the file lives.
    """
    import pickle

    from tcsc_sim.case import builtin_cases, load_case

    if case_arg in builtin_cases():
        return case_arg, case_arg
    case = load_case(case_arg)          # CaseError for a bad path; validated here, once
    digest = hashlib.sha1(pickle.dumps(case, protocol=4)).hexdigest()[:12]
    return f'{getattr(case, "name", "case")}@{digest}', case


def gen_buses(case) -> list[int]:
    """The generator terminal buses of ``case`` (its buses in case order for the SMIB: [1])."""
    gens = getattr(case, 'generators', None)
    if gens:
        return [int(g.bus) for g in gens]
    machines = getattr(case, 'machines', None)
    if machines and all(hasattr(m, 'bus') for m in machines):
        return [int(m.bus) for m in machines]
    if str(getattr(case, 'model', '')).startswith('smib'):
        return [1]
    raise ScreenError(f'case {getattr(case, "name", case)!r} does not list its generator buses; '
                      'give --faults B1,B2,...')


def all_buses(case) -> list[int]:
    buses = getattr(case, 'bus_numbers', None)
    if buses:
        return [int(b) for b in buses]
    raise ScreenError(f'case {getattr(case, "name", case)!r} does not list its buses; '
                      'give --faults B1,B2,...')


def _line_text(line, lines=()) -> str:
    """``F-T``, with ``:CKT`` only where the case has parallel circuits between F and T."""
    ckt = getattr(line, 'circuit', None) or getattr(line, 'ckt', None)
    pair = {line.from_bus, line.to_bus}
    parallel = sum(1 for ln in lines if {ln.from_bus, ln.to_bus} == pair) > 1
    return f'{line.from_bus}-{line.to_bus}' + (f':{ckt}' if ckt and parallel else '')


def parse_faults(spec: str, case) -> list[int]:
    spec = spec.strip()
    if spec == 'gen-terminals':
        return gen_buses(case)
    if spec == 'all-buses':
        return all_buses(case)
    try:
        buses = [int(x) for x in spec.split(',') if x.strip()]
    except ValueError:
        raise ScreenError(f'--faults is gen-terminals, all-buses or B1,B2,... (bus numbers); '
                          f'got {spec!r}') from None
    if not buses:
        raise ScreenError('--faults lists no bus')
    return list(dict.fromkeys(buses))


def parse_trips(spec: str) -> list[str]:
    """The items of ``--trip``: 'none', 'adjacent' or normalized line texts."""
    from tcsc_sim.events import ScenarioError, parse_line

    out = []
    for item in (x.strip() for x in spec.split(',')):
        if not item:
            continue
        if item in ('none', 'adjacent'):
            out.append(item)
            continue
        try:
            ln = parse_line(item)
        except ScenarioError as exc:
            raise ScreenError(f'--trip: {exc}') from None
        out.append(f'{ln[0]}-{ln[1]}' + (f':{ln[2]}' if len(ln) == 3 else ''))
    if not out:
        raise ScreenError('--trip lists nothing (none, adjacent or F-T[:CKT],...)')
    return list(dict.fromkeys(out))


def trips_for(bus: int, trips: Sequence[str], case) -> list[str]:
    """Post-fault topologies of a fault at ``bus``: '' (no switching) or a line text each."""
    out: list[str] = []
    for item in trips:
        if item == 'none':
            out.append('')
        elif item == 'adjacent':
            lines = getattr(case, 'lines', None)
            if lines is None:
                raise ScreenError(f'case {getattr(case, "name", case)!r} does not list its lines; '
                                  'give --trip F-T[:CKT],...')
            out += [_line_text(ln, lines) for ln in lines if bus in (ln.from_bus, ln.to_bus)]
        else:
            out.append(item)
    return list(dict.fromkeys(out))


def plan(case_arg: str, faults: str = 'gen-terminals', trip: str = 'none',
         controllers: Sequence[str] = ('none', 'lqr', 'coordinated'), *, metric: str = 'cct',
         tolerance_s: float = 1e-3, cycles: float | None = None, t_max_s: float = 1.0,
         duration_s: float = 5.0, params: dict | None = None) -> list[dict[str, Any]]:
    """The tasks of a screen, in plan order (fault, trip, controller); each a JSON-ready dict
    (except ``case`` for a case given by path: the loaded case object) with its ``task_id``."""
    from tcsc_control.registry import available_controllers

    if metric not in ('cct', 'verdict'):
        raise ScreenError(f"--metric is cct or verdict, got {metric!r}")
    if metric == 'verdict' and (cycles is None or not cycles >= 0):
        raise ScreenError('--metric verdict needs --cycles X (the fault duration, >= 0)')
    if metric == 'cct' and not tolerance_s > 0:
        raise ScreenError(f'--tolerance must be > 0, got {tolerance_s}')
    controllers = list(dict.fromkeys(c.strip() for c in controllers if c.strip()))
    unknown = [c for c in controllers if c not in available_controllers()]
    if unknown or not controllers:
        raise ScreenError(f'unknown controller(s) {unknown}; available: {available_controllers()}')
    label, case_ref = _case_label(case_arg)
    from tcsc_sim.case import load_case
    case = load_case(case_ref)
    trips = parse_trips(trip)
    tasks = []
    for bus in parse_faults(faults, case):
        for tr in trips_for(bus, trips, case):
            for ctrl in controllers:
                spec = {'case': label, 'fault_bus': bus, 'trip': tr, 'controller': ctrl,
                        'params': dict(params or {}), 'metric': metric,
                        'tolerance_s': float(tolerance_s) if metric == 'cct' else None,
                        'cycles': None if metric == 'cct' else float(cycles),
                        't_max_s': float(t_max_s), 'duration_s': float(duration_s)}
                spec['task_id'] = task_id(spec)
                spec['case_ref'] = case_ref
                tasks.append(spec)
    return tasks


def task_id(spec: dict[str, Any]) -> str:
    """Stable id of a task: a hash of everything that determines its result."""
    keys = ('case', 'fault_bus', 'trip', 'controller', 'params', 'metric', 'tolerance_s', 'cycles',
            't_max_s', 'duration_s')
    text = json.dumps({k: spec[k] for k in keys}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------ one task
_CASES: dict[str, Any] = {}


def _worker_case(ref):
    """The case of a task (built-in names are loaded once per worker process)."""
    if not isinstance(ref, str):
        return ref
    if ref not in _CASES:
        from tcsc_sim.case import load_case
        _CASES[ref] = load_case(ref)
    return _CASES[ref]


def screen_task(task: dict[str, Any]) -> dict[str, Any]:
    """One screen cell: a pure function of the task (runs on a worker)."""
    import numpy as np

    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Fault, Scenario, parse_line
    from tcsc_sim.routines.cct import critical_clearing_time
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    case = _worker_case(task['case_ref'])
    name, params = task['controller'], task.get('params') or {}
    factory = None if name == 'none' else (lambda sim: make_controller(name, sim, **params))
    trip = parse_line(task['trip']) if task['trip'] else None
    bus = int(task['fault_bus'])
    if task['metric'] == 'cct':
        res = critical_clearing_time(case, bus, controller_factory=factory, trip_line=trip,
                                     t_min_s=0.0, t_max_s=task['t_max_s'],
                                     tolerance_s=task['tolerance_s'], duration_s=task['duration_s'])
        return {'cct_s': res.cct_s, 'cct_cycles': res.cct_cycles,
                'bracket_hit': res.bracket_hit or None, 'evaluations': res.evaluations}
    f_hz = float(getattr(case, 'f_hz', None) or 60.0)
    scen = Scenario(events=(Fault(bus=bus, t_s=0.0, duration_s=task['cycles'] / f_hz,
                                  trip_line=trip),), duration_s=task['duration_s'],
                    name=f'screen bus {bus}')
    sim = make_simulator(case, scen)
    traj = run_closed_loop(sim, factory(sim) if factory else None, stop_on_loss=True)
    rel = np.asarray(traj.rel_angles_rad)
    peak = float(np.degrees(np.max(np.abs(rel - rel[0])))) if rel.size else 0.0
    return {'stable': bool(traj.stable), 'lost_synchronism_at_s': traj.lost_synchronism_at_s,
            'peak_deg': peak if traj.stable else None}


def _row(task: dict[str, Any], out: Outcome) -> dict[str, Any]:
    row = {k: None for k in FIELDS}
    row.update({k: task[k] for k in ('task_id', 'case', 'fault_bus', 'trip', 'controller', 'metric',
                                     'tolerance_s', 'cycles')})
    if out.ok:
        row.update(out.value)
    else:
        row['error'] = out.error
    return row


# ------------------------------------------------------------------------------ ranking
def rank_rows(rows: Iterable[dict[str, Any]], order: dict[str, int]) -> list[dict[str, Any]]:
    """Weakest first (see the module docstring); ties in plan order; ``rank`` set (errors: None)."""
    def key(r):
        pos = order.get(r['task_id'], len(order))
        if r.get('error'):
            return (2, 0.0, pos)
        if r['metric'] == 'cct':
            return (0, -1.0 if r['cct_s'] is None else r['cct_s'], pos)
        if not r['stable']:
            return (0, r['lost_synchronism_at_s'] or 0.0, pos)
        return (1, -(r['peak_deg'] or 0.0), pos)
    ranked = sorted(rows, key=key)
    n = 0
    for r in ranked:
        if r.get('error'):
            r['rank'] = None
        else:
            n += 1
            r['rank'] = n
    return ranked


def weakest_by_controller(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each controller's weakest row (rows ranked)."""
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        if not r.get('error') and r['controller'] not in out:
            out[r['controller']] = {k: r[k] for k in ('fault_bus', 'trip', 'cct_cycles', 'stable',
                                                      'rank')}
    return out


# ------------------------------------------------------------------------------ output files
def _cell(v) -> str:
    if v is None:
        return ''
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _parse(field: str, text: str):
    if text == '':
        return None if field != 'trip' else ''
    if field in _INT:
        return int(text)
    if field in _FLOAT:
        return float(text)
    if field in _BOOL:
        return text == 'True'
    return text


class ResultFile:
    """Rows of a screen in a CSV (``.csv``) or JSON-lines file, appended as tasks complete."""

    def __init__(self, path: str, kind: str) -> None:
        self.path, self.kind = path, kind

    def read(self) -> list[dict[str, Any]]:
        """The complete rows already in the file (a partial last line is dropped from the file)."""
        if not os.path.exists(self.path) or os.path.getsize(self.path) == 0:
            return []
        with open(self.path, encoding='utf-8') as fh:
            text = fh.read()
        if not text.endswith('\n'):           # interrupted mid-write: drop the partial line
            text = text[:text.rfind('\n') + 1]
            with open(self.path, 'w', encoding='utf-8') as fh:
                fh.write(text)
        rows = []
        if self.kind == 'csv':
            reader = csv.reader(io.StringIO(text))
            header = next(reader, None)
            if header is None:
                return []
            if tuple(header) != FIELDS:
                raise ScreenError(f'{self.path}: not a screen CSV (header {header})')
            for rec in reader:
                if len(rec) != len(FIELDS):
                    continue
                rows.append({f: _parse(f, v) for f, v in zip(FIELDS, rec)})
        else:
            for line in text.splitlines():
                if line.strip():
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError:
                        continue
                    if isinstance(rec, dict) and 'task_id' in rec:
                        rows.append({f: rec.get(f) for f in FIELDS})
        return rows

    def start(self) -> None:
        """Open for appending (a header first if the file is new)."""
        new = not os.path.exists(self.path) or os.path.getsize(self.path) == 0
        d = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(d, exist_ok=True)
        self._fh = open(self.path, 'a', encoding='utf-8', newline='')
        if new and self.kind == 'csv':
            self._fh.write(self._format_csv(None))
            self._fh.flush()

    def _format_csv(self, row) -> str:
        buf = io.StringIO()
        csv.writer(buf, lineterminator='\n').writerow(
            FIELDS if row is None else [_cell(row[f]) for f in FIELDS])
        return buf.getvalue()

    def _format(self, row) -> str:
        if self.kind == 'csv':
            return self._format_csv(row)
        return json.dumps({f: row[f] for f in FIELDS}) + '\n'

    def append(self, row: dict[str, Any]) -> None:
        self._fh.write(self._format(row))
        self._fh.flush()

    def close(self) -> None:
        fh = getattr(self, '_fh', None)
        if fh is not None:
            fh.close()
            self._fh = None

    def rewrite(self, rows: Sequence[dict[str, Any]]) -> None:
        """Replace the file by ``rows`` (ranked), atomically."""
        self.close()
        tmp = f'{self.path}.tmp{os.getpid()}'
        with open(tmp, 'w', encoding='utf-8', newline='') as fh:
            if self.kind == 'csv':
                fh.write(self._format_csv(None))
            for r in rows:
                fh.write(self._format(r))
        os.replace(tmp, self.path)


# ------------------------------------------------------------------------------ the screen
def run_screen(tasks: Sequence[dict[str, Any]], engine: Engine | None = None, *,
               files: Sequence[ResultFile] = (), progress: bool = False) -> dict[str, Any]:
    """Run the tasks not already in ``files``; the ranked result (JSON-ready).

    Raises ScreenError when a file holds rows of another screen.
    """
    engine = engine if engine is not None else Engine(0)
    order = {t['task_id']: i for i, t in enumerate(tasks)}
    done: dict[str, dict[str, Any]] = {}
    for f in files:
        for r in f.read():
            if r['task_id'] not in order:
                raise ScreenError(f'{f.path} holds rows of another screen (task {r["task_id"]} is '
                                  'not in this one); give another file or remove it')
            if (r.get('error') or '').startswith('engine:'):
                continue                  # the engine failed, not the task: run it again
            done.setdefault(r['task_id'], r)
    todo = [t for t in tasks if t['task_id'] not in done]
    resumed = len(done)
    for f in files:
        f.start()
    t0 = time.perf_counter()
    bar = Progress(len(tasks), 'screen', done=resumed, enabled=None if progress else False)

    def record(i: int, out: Outcome) -> None:
        row = _row(todo[i], out)
        done[row['task_id']] = row
        for f in files:
            f.append(row)

    try:
        engine.map(screen_task, todo, errors='row', on_result=record, progress=bar, name='screen',
                   priorities=[_COST.get(t['controller'], 10.0) for t in todo])
    finally:
        for f in files:
            f.close()
    rows = rank_rows([dict(r) for r in done.values()], order)
    for f in files:
        f.rewrite(rows)
    first = tasks[0] if tasks else {}
    return {'case': first.get('case'), 'metric': first.get('metric'),
            'settings': {k: first.get(k) for k in ('tolerance_s', 'cycles', 't_max_s', 'duration_s')},
            'tasks': len(tasks), 'resumed_rows': resumed, 'ran_rows': len(todo),
            'errors': sum(1 for r in rows if r.get('error')),
            'engine': engine.describe(), 'wall_time_s': time.perf_counter() - t0,
            'weakest': weakest_by_controller(rows), 'rows': rows}


def format_table(res: dict[str, Any]) -> str:
    metric = res['metric']
    s = res['settings']
    what = (f'CCT, bisection to {s["tolerance_s"] * 1e3:g} ms over [0, {s["t_max_s"]:g}] s'
            if metric == 'cct' else f'verdict after a {s["cycles"]:g}-cycle fault')
    lines = [f'screen of {res["case"]}: {what}, {s["duration_s"]:g}-s runs; {res["tasks"]} tasks '
             f'({res["resumed_rows"]} from the output file), engine {res["engine"]["kind"]}, '
             f'{res["wall_time_s"]:.1f} s', '']
    if metric == 'cct':
        lines.append(f'{"rank":>4s}  {"fault":>5s}  {"trip":10s} {"controller":22s} {"CCT (cycles)":>12s}  note')
    else:
        lines.append(f'{"rank":>4s}  {"fault":>5s}  {"trip":10s} {"controller":22s} {"verdict":18s} peak (deg)')
    for r in res['rows']:
        rank = '' if r['rank'] is None else str(r['rank'])
        head = f'{rank:>4s}  {r["fault_bus"]:>5d}  {(r["trip"] or "—"):10s} {r["controller"]:22s}'
        if r.get('error'):
            lines.append(f'{head} ERROR {r["error"]}')
        elif metric == 'cct':
            c = r['cct_cycles']
            cell = '0 (unstable)' if c is None else f'{c:.2f}'
            note = f'≥ (stable at {s["t_max_s"]:g} s)' if r['bracket_hit'] == 'upper' else ''
            lines.append(f'{head} {cell:>12s}  {note}')
        else:
            v = 'stable' if r['stable'] else f'lost sync at {r["lost_synchronism_at_s"]:.2f} s'
            peak = '' if r['peak_deg'] is None else f'{r["peak_deg"]:.1f}'
            lines.append(f'{head} {v:18s} {peak}')
    if res['weakest']:
        lines += ['', 'weakest per controller: ' + '; '.join(
            f'{c}: bus {w["fault_bus"]}' + (f' trip {w["trip"]}' if w['trip'] else '') +
            (f' ({w["cct_cycles"]:.2f} c)' if metric == 'cct' and w['cct_cycles'] is not None else '')
            for c, w in res['weakest'].items())]
    if res['errors']:
        lines.append(f'{res["errors"]} task(s) raised; their rows hold the error')
    return '\n'.join(lines)


def plot_heatmap(res: dict[str, Any], path: str) -> str:
    """Heatmap fault location (× trip) against controller: CCT in cycles (verdict: stable or not);
    each controller's weakest cell boxed, the weakest overall boxed thick; errors hatched grey."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Rectangle

    rows = res['rows']
    metric = res['metric']
    locs = list(dict.fromkeys((r['fault_bus'], r['trip']) for r in sorted(
        rows, key=lambda r: (r['fault_bus'], r['trip']))))
    ctrls = list(dict.fromkeys(r['controller'] for r in rows))
    grid = np.full((len(locs), len(ctrls)), np.nan)
    text = [['' for _ in ctrls] for _ in locs]
    err = np.zeros_like(grid, dtype=bool)
    for r in rows:
        i, j = locs.index((r['fault_bus'], r['trip'])), ctrls.index(r['controller'])
        if r.get('error'):
            err[i, j], text[i][j] = True, 'err'
        elif metric == 'cct':
            grid[i, j] = 0.0 if r['cct_cycles'] is None else r['cct_cycles']
            text[i][j] = (f'≥{grid[i, j]:.1f}' if r['bracket_hit'] == 'upper' else f'{grid[i, j]:.2f}')
        else:
            grid[i, j] = 1.0 if r['stable'] else 0.0
            text[i][j] = 'stable' if r['stable'] else 'loses'
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(ctrls), 1.2 + 0.45 * len(locs)))
    im = ax.imshow(np.ma.masked_invalid(grid), cmap='RdYlGn', aspect='auto')
    ax.set_facecolor('0.85')
    for i in range(len(locs)):
        for j in range(len(ctrls)):
            ax.text(j, i, text[i][j], ha='center', va='center', fontsize=8)
            if err[i, j]:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch='//',
                                       color='0.4', lw=0))
    weak = res.get('weakest', {})
    best = next((r for r in rows if not r.get('error')), None)
    for c, w in weak.items():
        i, j = locs.index((w['fault_bus'], w['trip'])), ctrls.index(c)
        thick = best is not None and (w['fault_bus'], w['trip'], c) == (
            best['fault_bus'], best['trip'], best['controller'])
        ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec='k', lw=3.0 if thick else 1.5))
    ax.set_xticks(range(len(ctrls)), ctrls, rotation=20)
    ax.set_yticks(range(len(locs)), [f'bus {b}' + (f', trip {t}' if t else '') for b, t in locs])
    ax.set_xlabel('controller')
    ax.set_ylabel('fault location')
    cb = fig.colorbar(im, ax=ax)
    cb.set_label('CCT (cycles)' if metric == 'cct' else 'stable (1) / loses synchronism (0)')
    title = (f'{res["case"]}: CCT (cycles), boxed: weakest per controller' if metric == 'cct'
             else f'{res["case"]}: {res["settings"]["cycles"]:g}-cycle fault')
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------ CLI
def _run(args: argparse.Namespace) -> int:
    tasks = plan(args.case, args.faults, args.trip, args.controllers.split(','), metric=args.metric,
                 tolerance_s=args.tolerance, cycles=args.cycles, t_max_s=args.t_max,
                 duration_s=args.duration)
    files = [ResultFile(p, k) for p, k in ((args.csv, 'csv'), (args.jsonl, 'jsonl')) if p]
    engine = engine_from_args(args)
    try:
        res = run_screen(tasks, engine, files=files, progress=not args.json)
    except KeyboardInterrupt:
        where = ', '.join(f.path for f in files)
        print('tcsc_study screen: interrupted' + (f'; finished rows are in {where} (rerun to resume)'
                                                   if where else ''), file=sys.stderr)
        return 130
    finally:
        engine.close()
    if args.plot:
        res['plot'] = plot_heatmap(res, args.plot)
    if args.json:
        print(json.dumps(res))
    else:
        print(format_table(res))
        for f in files:
            print(f'rows in {f.path}')
        if args.plot:
            print(f'heatmap in {args.plot}')
    return 0


def _check(args: argparse.Namespace) -> int | None:
    if args.workers is not None and args.workers < 0:
        print('tcsc_study screen: error: --workers must be >= 0', file=sys.stderr)
        return 2
    return None


def register(subparsers) -> None:
    from tcsc_sim.case import CaseError
    from tcsc_sim.events import ScenarioError
    from tcsc_control.interface import ControllerConfigError

    p = add_study(subparsers, 'screen', help='contingency screening: CCT or verdict per fault, '
                  'post-fault topology and controller, weakest first (Dask)', doc=__doc__, run=_run,
                  check=_check, errors=(ScreenError, EngineError, CaseError, ScenarioError,
                                        ControllerConfigError, OSError),
                  case=('four_machine', 'case name or YAML path (default four_machine)'),
                  json_help='print one JSON object (ranked rows, weakest per controller); no '
                            'progress bar')
    p.add_argument('--faults', default='gen-terminals', metavar='gen-terminals|all-buses|B1,B2,...',
                   help='fault locations (default gen-terminals)')
    p.add_argument('--trip', default='none', metavar='none|adjacent|F-T[:CKT],...',
                   help='post-fault topologies: no switching, each line at the fault bus opened at '
                        'clearing, or these lines (comma-separated, may be mixed; default none)')
    p.add_argument('--controllers', default=DEFAULT_CONTROLLERS, metavar='C1,C2,...',
                   help=f'registry names (tcsc_control.registry; default {DEFAULT_CONTROLLERS})')
    p.add_argument('--metric', default='cct', choices=('cct', 'verdict'),
                   help='cct: critical clearing time by bisection; verdict: stable after --cycles')
    p.add_argument('--cycles', type=float, default=None, metavar='X',
                   help='fault duration (cycles) for --metric verdict')
    p.add_argument('--tolerance', type=float, default=1e-3, metavar='S',
                   help='CCT bisection tolerance in s (default 1e-3)')
    p.add_argument('--t-max', type=float, default=1.0, metavar='S',
                   help='upper end of the CCT bracket (s, default 1)')
    p.add_argument('--duration', type=float, default=5.0, metavar='S',
                   help='simulated time of each stability check (s, default 5)')
    p.add_argument('--csv', default='', metavar='FILE',
                   help='write rows here as they complete; rerun with it to resume; ranked at the end')
    p.add_argument('--jsonl', default='', metavar='FILE', help='the same as JSON lines')
    p.add_argument('--plot', default='', metavar='FILE',
                   help='heatmap PNG: fault location × controller, weakest cells boxed')
    add_engine_arguments(p, default_workers_=None)
