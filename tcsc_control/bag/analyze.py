"""``tcsc_analyze BAG [BAG ...]``: metrics, CSV export and figures of recorded runs (no ROS needed).

Exit codes: 0 success, 2 a bag could not be analysed (the message says which and why),
1 usage errors (argparse).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

from tcsc_control.bag.errors import BagError
from tcsc_control.bag.reader import RunData, read_run
from tcsc_control.bag.run_metrics import compute_metrics

PROG = 'tcsc_analyze'


def load_runs(paths: Sequence[str], *, strict: bool = True, auth_key: bytes | None = None) -> list[RunData]:
    """Read every bag (raises the first BagError); with ``auth_key`` every message is verified."""
    return [read_run(p, strict=strict, auth_key=auth_key) for p in paths]


def analyze_runs(runs: Sequence[RunData], **metric_options: Any) -> dict[str, Any]:
    """The ``--json`` object ``{"runs": [...]}`` of already-read runs (JSON-safe: NaN -> null).
    A run read with a key carries ``auth``: messages verified, the run's nonce and the rejected
    ones per reason and topic (left out of every metric)."""
    out = []
    for r in runs:
        m = compute_metrics(r, **metric_options)
        if r.auth is not None:
            m['auth'] = r.auth
        out.append(m)
    return _jsonable({'runs': out})


def analyze_bags(paths: Sequence[str], *, plot_dir: str | None = None, csv_dir: str | None = None,
                 strict: bool = True, auth_key: bytes | None = None, **metric_options: Any) -> dict[str, Any]:
    """Read and analyse ``paths`` (optionally writing figures / CSV); returns ``{"runs": [...]}``.

    ``metric_options``: ``settle_band_deg``, ``mode_window_s``, ``speed_window_s``, ``u_limits``
    (see run_metrics.compute_metrics). Raises BagError subclasses with a specific message.
    """
    runs = load_runs(paths, strict=strict, auth_key=auth_key)
    result = analyze_runs(runs, **metric_options)
    if csv_dir:
        for r in runs:
            export_csv(r, csv_dir)
    if plot_dir:
        from tcsc_control.bag.plots import plot_runs
        plot_runs(runs, plot_dir)
    return result


def _safe(name: str) -> str:
    return name.strip('/').replace('/', '__') or 'root'


def export_csv(run: RunData, out_dir: str | Path) -> list[Path]:
    """Per-topic CSV files of one run (columns: bag stamp, t_s, sample, the labelled values)."""
    out = Path(out_dir) / _safe(Path(run.path.rstrip('/')).name)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for s in run.series.values():
        path = out / f'{_safe(s.topic)}.csv'
        with path.open('w', newline='', encoding='utf-8') as fh:
            w = csv.writer(fh)
            w.writerow(['stamp_ns', 't_s', 'sample'] + s.labels)
            for i in range(s.count):
                w.writerow([int(s.stamp_ns[i]), repr(float(s.t_s[i])), int(s.sample[i])]
                           + [repr(float(v)) for v in s.values[i]])
        files.append(path)
    if run.events:
        path = out / 'events.csv'
        with path.open('w', newline='', encoding='utf-8') as fh:
            w = csv.writer(fh)
            w.writerow(['t_s', 'sample', 'event', 'bus_from', 'bus_to'])
            for e in run.events:
                w.writerow([repr(e.t_s), e.sample, e.name, e.bus_from, e.bus_to])
        files.append(path)
    if run.diagnostics:
        path = out / 'diagnostics.csv'
        with path.open('w', newline='', encoding='utf-8') as fh:
            w = csv.writer(fh)
            w.writerow(['stamp_ns', 'name', 'level', 'message', 'key', 'value'])
            for d in run.diagnostics:
                for k, v in d.values.items():
                    w.writerow([d.stamp_ns, d.name, d.level, d.message, k, v])
        files.append(path)
    return files


def _fmt(v: Any) -> str:
    if v is None:
        return '—'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, float):
        return f'{v:.4g}' if math.isfinite(v) else str(v)
    if isinstance(v, list):
        return ' '.join(_fmt(x) for x in v) if v else '—'
    if isinstance(v, dict):
        return ', '.join(f'{k}={_fmt(x)}' for k, x in v.items()) if v else '—'
    return str(v)


def _voltage(v: dict[str, Any]) -> str:
    if not v:
        return '—'
    flag = '  OUTSIDE [0.8, 1.2]' if v['outside_band'] else ''
    return f'{v["min_after_clearing_pu"]:.3f} … {v["max_after_clearing_pu"]:.3f}{flag}'


def _rows(m: dict[str, Any]) -> list[tuple[str, str]]:
    machines = ' '.join(str(i) for i in m['machines'])
    modes = '; '.join(f'{x["freq_hz"]:.3f} Hz ζ={x["damping_ratio"]:.3f}' for x in m['modes'])
    resid = f' (residual {m["modes"][0]["residual"]:.2g})' if m['modes'] else ''
    return [
        ('stable', _fmt(m['stable'])),
        (f'first-swing peak (deg), machines {machines}', _fmt(m['peak_deg'])),
        ('rel. angle min / max (deg)', f'{_fmt(m["rel_angle_deg"]["min"])} / '
                                       f'{_fmt(m["rel_angle_deg"]["max"])}'),
        ('rel. angle final (deg)', _fmt(m['rel_angle_deg']['final'])),
        ('settling time (s)', _fmt(m['settling_s'])),
        ('dominant modes', (modes or '—') + resid),
        ('∫|ωi − ω1| dt 2–10 s (p.u.·s)', _fmt(m['speed_dev_integral'])),
        ('control energy Σu²h', _fmt(m['control_energy'])),
        ('time at TCSC limit (s)', _fmt(m['time_at_limit_s'])),
        ('TCSC-bus |V| after clearing (p.u.)', _voltage(m.get('tcsc_bus_voltage') or {})),
        ('controller step time (ms)', _fmt(m['step_time_ms'])),
        ('rejected / missed messages', f'{m["rejected"]} / {m["missed"]}'),
        ('recorder dropped / missing samples', f'{m["dropped"]} / {_fmt(m["missing_samples"])}'),
        ('messages', _fmt(m['messages'])),
    ] + ([('authentication (verified / rejected)',
           f"{m['auth']['verified']} / " + (', '.join(f'{reason}: {_fmt(t)}' for reason, t in
                                                      m['auth']['rejected'].items()) or 'none'))]
         if m.get('auth') else [])


def format_table(m: dict[str, Any]) -> str:
    rows = _rows(m)
    width = max(len(k) for k, _ in rows)
    return '\n'.join([f'== {m["bag"]}'] + [f'{k:<{width}}  {v}' for k, v in rows])


def format_compare(ms: list[dict[str, Any]]) -> str:
    table = [[k for k, _ in _rows(ms[0])]] + [[v for _, v in _rows(m)] for m in ms]
    names = ['metric'] + [Path(m['bag'].rstrip('/')).name for m in ms]
    widths = [max(len(names[c]), *(len(x) for x in table[c])) for c in range(len(table))]
    lines = ['  '.join(n.ljust(w) for n, w in zip(names, widths))]
    lines.append('  '.join('-' * w for w in widths))
    for r in range(len(table[0])):
        lines.append('  '.join(table[c][r].ljust(widths[c]) for c in range(len(table))).rstrip())
    return '\n'.join(lines)


def _jsonable(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_jsonable(v) for v in x]
    return x


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description='Metrics, CSV and figures of tcsc_wac bags.')
    p.add_argument('bags', nargs='+', metavar='BAG', help='rosbag2 folder (or .mcap file)')
    p.add_argument('--json', action='store_true', help='print one JSON object {"runs": [...]}')
    p.add_argument('--csv', metavar='DIR', help='write per-topic CSV files into DIR/<bag>/')
    p.add_argument('--plot', metavar='DIR', help='write PNG figures (runs overlaid) into DIR')
    p.add_argument('--compare', action='store_true', help='print the runs side by side')
    p.add_argument('--lenient', action='store_true',
                   help='skip and count malformed arrays instead of failing')
    p.add_argument('--u-limits', nargs=2, type=float, metavar=('UMIN', 'UMAX'),
                   help='TCSC command limits (p.u.) for the time at a limit')
    p.add_argument('--settle-band-deg', type=float, default=1.0,
                   help='settling band around the final relative angles (deg, default 1)')
    p.add_argument('--mode-window-s', type=float, default=10.0,
                   help='post-fault window of the mode fit (s, default 10)')
    p.add_argument('--auth-key-file', metavar='FILE',
                   help='verify every message with this pre-shared key (msg_defs.auth); failing ones '
                        'are counted per reason and left out of the metrics')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.settle_band_deg > 0 or not args.mode_window_s > 0:
        print(f'{PROG}: error: --settle-band-deg and --mode-window-s must be > 0', file=sys.stderr)
        return 1
    key = None
    if args.auth_key_file:
        from msg_defs.auth import KeyFileError, load_key_file
        try:
            key = load_key_file(args.auth_key_file)
        except KeyFileError as exc:
            print(f'{PROG}: error: {exc}', file=sys.stderr)
            return 2
    try:
        runs = load_runs(args.bags, strict=not args.lenient, auth_key=key)
        result = analyze_runs(runs, settle_band_deg=args.settle_band_deg,
                              mode_window_s=args.mode_window_s,
                              u_limits=tuple(args.u_limits) if args.u_limits else None)
    except BagError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2
    written: list[Path] = []
    try:
        if args.csv:
            for r in runs:
                written += export_csv(r, args.csv)
        if args.plot:
            from tcsc_control.bag.plots import plot_runs
            written += plot_runs(runs, args.plot)
    except OSError as exc:
        print(f'{PROG}: error: cannot write output: {exc}', file=sys.stderr)
        return 2
    try:
        _print_result(args, result)
    except BrokenPipeError:  # output piped into head & co
        sys.stderr.close()
        return 0
    for f in written:
        print(f'wrote {f}', file=sys.stderr)
    return 0


def _print_result(args: argparse.Namespace, result: dict[str, Any]) -> None:
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write('\n')
    elif args.compare and len(result['runs']) > 1:
        print(format_compare(result['runs']))
    else:
        print('\n\n'.join(format_table(m) for m in result['runs']))


if __name__ == '__main__':
    sys.exit(main())
