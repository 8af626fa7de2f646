"""``tcsc_study results``: regenerate the claims tables of the README and docs from the current code.

Every study that makes claims (chapter3, chapter4, chapter5, delay, placement) runs its round-off ensemble
(tcsc_sim.routines.ensemble.ROUND_OFF) once per numpy kernel path — this machine's default, the AVX2 path
and the baseline path, each in its own process because numpy fixes its kernels at import — and the
members of all paths are merged before the verdicts and spreads are computed. The output is one
markdown file (default ``docs/results.md``) headed by the machine, the numpy version, the kernel
paths and the commit that produced it. Not part of CI: it takes a while (tens of minutes).
"""
from __future__ import annotations

import argparse
import datetime
import importlib
import json
import math
import os
import platform
import subprocess
import sys
from typing import Sequence

#: study module -> its CLI subcommand (each has --ensemble --json and ensemble_markdown(raw))
STUDIES = ('chapter3', 'chapter4', 'chapter5', 'delay', 'placement')
#: variants run besides: (label, study module, extra CLI arguments) — the first version's placement
VARIANTS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ('chapter4-tcsc67', 'chapter4', ('--case', 'four_machine_tcsc67')),
    ('chapter5-tcsc67', 'chapter5', ('--study', '5.9.4', '--four-case', 'four_machine_detailed_tcsc67')),
)
#: NPY_DISABLE_CPU_FEATURES settings beside the default ('' = this machine's default path)
KERNEL_PATHS = ('', 'X86_V4 AVX512_ICL AVX512_SPR', 'X86_V3 X86_V4 AVX512_ICL AVX512_SPR')


def finite_json(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no NaN or inf)."""
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def print_ensemble(raw: dict, markdown, as_json: bool, file=None) -> None:
    """What every study's ``--ensemble`` prints: the raw runs as one JSON object (``--json``), or
    ``markdown(raw)``."""
    file = sys.stdout if file is None else file
    if as_json:
        json.dump(finite_json(raw), file, allow_nan=False, default=float)
        file.write('\n')
    else:
        text = markdown(raw)
        file.write(text if text.endswith('\n') else text + '\n')


class ResultsError(RuntimeError):
    """A study process failed (message names the study, the kernel path and its stderr tail)."""


def _env(disabled: str) -> dict[str, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MPLBACKEND='Agg')
    env.pop('NPY_DISABLE_CPU_FEATURES', None)
    if disabled:
        env['NPY_DISABLE_CPU_FEATURES'] = disabled
    return env


def kernel_level(disabled: str) -> str:
    """The numpy x86 level a process started with ``NPY_DISABLE_CPU_FEATURES=disabled`` runs."""
    code = 'from tcsc_sim.routines.ensemble import kernel_path; print(kernel_path()["level"])'
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True,
                          env=_env(disabled), timeout=120).stdout.strip()


def distinct_paths(paths: Sequence[str] = KERNEL_PATHS) -> list[str]:
    """The settings of ``paths`` that give distinct kernel levels on this machine (first kept)."""
    seen: dict[str, str] = {}
    for p in paths:
        seen.setdefault(kernel_level(p), p)
    return list(seen.values())


def _start(study: str, disabled: str, extra_args: Sequence[str] = ()) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'tcsc_control.study.cli', study, '--ensemble', '--json',
           *extra_args]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(disabled))


def _finish(proc: subprocess.Popen, study: str, disabled: str) -> dict:
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise ResultsError(f'{study} under NPY_DISABLE_CPU_FEATURES={disabled!r} failed '
                           f'(exit {proc.returncode}): {err[-2000:]}')
    return json.loads(out)


def run_paths(study: str, paths: Sequence[str], extra_args: Sequence[str] = ()) -> list[dict]:
    """The study under every kernel path, the processes side by side (one core each)."""
    procs = [_start(study, p, extra_args) for p in paths]
    return [_finish(proc, study, p) for proc, p in zip(procs, paths)]


def machine_header(paths: Sequence[str], levels: Sequence[str]) -> str:
    import numpy as np

    cpu = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as fh:
            cpu = next((ln.split(':', 1)[1].strip() for ln in fh if ln.startswith('model name')), cpu)
    except OSError:
        pass
    try:
        commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], capture_output=True,
                                text=True, cwd=os.path.dirname(__file__), timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ''
    kp = ', '.join(f'{lvl} (`NPY_DISABLE_CPU_FEATURES="{p}"`)' if p else f'{lvl} (default)'
                   for p, lvl in zip(paths, levels))
    return '\n'.join([
        '# Results over round-off ensembles (generated)', '',
        'Generated by `tcsc_study results` — do not edit by hand. Every verdict is taken over all',
        'members of every kernel path below; "fragile" means the members disagree.', '',
        f'* machine: {cpu}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}',
        f'* Python {platform.python_version()}, numpy {np.__version__}',
        f'* numpy kernel paths: {kp}',
        f'* commit: {commit or "unknown"}; date: {datetime.date.today().isoformat()}', '', ''])


def regenerate(studies: Sequence[str] = STUDIES, paths: Sequence[str] | None = None,
               progress=None, raw_dir: str | None = None, reuse: bool = False) -> str:
    """The whole results document (markdown).

    ``raw_dir``: each study's raw ensemble per kernel level is saved there as
    ``<study>.<level>.json``; with ``reuse`` an existing file is read instead of re-running.
    """
    from tcsc_sim.routines.ensemble import merge_runs

    paths = distinct_paths() if paths is None else list(paths)
    levels = [kernel_level(p) for p in paths]
    jobs = [(name, name, ()) for name in studies] + [v for v in VARIANTS if v[1] in studies]
    sections = []
    for label, study, extra in jobs:
        caches = [os.path.join(raw_dir, f'{label}.{lvl}.json') if raw_dir else None for lvl in levels]
        if reuse and all(c and os.path.exists(c) for c in caches):
            parts = []
            for c in caches:
                try:
                    with open(c, encoding='utf-8') as fh:
                        parts.append(json.load(fh))
                except (OSError, ValueError) as exc:
                    raise ResultsError(f'cannot reuse {c}: {exc}; delete it or run without '
                                       '--reuse') from None
        else:
            if progress:
                progress(f'[results] {label} on {", ".join(levels)}')
            parts = run_paths(study, paths, extra)
            for c, part in zip(caches, parts):
                if c:
                    os.makedirs(raw_dir, exist_ok=True)
                    with open(c, 'w', encoding='utf-8') as fh:
                        json.dump(part, fh)
        module = importlib.import_module(f'tcsc_control.study.{study}')
        title = '' if not extra else f'\n*Variant `{label}`: `tcsc_study {study} {" ".join(extra)}`.*\n\n'
        sections.append(title + module.ensemble_markdown(merge_runs(parts)))
    return machine_header(paths, levels) + '\n'.join(sections)


def merge_files(study: str, paths: Sequence[str]) -> dict:
    """The raw ensembles saved in ``paths`` (``tcsc_study STUDY --ensemble --json``, e.g. one per
    numpy kernel path) merged into one (tcsc_sim.routines.ensemble.merge_runs).

    Raises
    ------
    ResultsError
        A file is unreadable or not JSON, or the parts do not merge.
    """
    from tcsc_sim.routines.ensemble import merge_runs

    parts = []
    for path in paths:
        try:
            with open(path, encoding='utf-8') as fh:
                parts.append(json.load(fh))
        except (OSError, ValueError) as exc:
            raise ResultsError(f'cannot read {path}: {exc}') from None
    try:
        return merge_runs(parts)
    except (ValueError, KeyError) as exc:
        raise ResultsError(f'cannot merge the {study} ensembles: {exc}') from None


def _main(args: argparse.Namespace) -> int:
    studies = args.studies.split(',') if args.studies else list(STUDIES)
    unknown = sorted(set(studies) - set(STUDIES))
    if unknown:
        print(f'tcsc_study results: unknown stud{"y" if len(unknown) == 1 else "ies"} {unknown}; '
              f'allowed: {list(STUDIES)}', file=sys.stderr)
        return 2
    if args.merge:
        if len(studies) != 1:
            print('tcsc_study results: --merge needs one study (--studies NAME)', file=sys.stderr)
            return 2
        try:
            raw = merge_files(studies[0], args.merge)
        except ResultsError as exc:
            print(f'tcsc_study results: {exc}', file=sys.stderr)
            return 2
        module = importlib.import_module(f'tcsc_control.study.{studies[0]}')
        print_ensemble(raw, module.ensemble_markdown, args.json)
        return 0
    try:
        text = regenerate(studies, progress=lambda s: print(s, file=sys.stderr, flush=True),
                          raw_dir=args.raw_dir, reuse=args.reuse)
    except ResultsError as exc:
        print(f'tcsc_study results: {exc}', file=sys.stderr)
        return 1
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, 'w', encoding='utf-8') as fh:
        fh.write(text)
    print(f'wrote {args.out}', file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser('results', help='regenerate the claims tables over round-off ensembles',
                              description=__doc__.splitlines()[0])
    p.add_argument('--out', default='docs/results.md', metavar='FILE',
                   help='markdown file to write (default docs/results.md)')
    p.add_argument('--studies', default='', metavar='LIST',
                   help=f'comma-separated subset of {",".join(STUDIES)} (default: all)')
    p.add_argument('--raw-dir', default=None, metavar='DIR',
                   help='save each raw ensemble as DIR/<study>.<kernel level>.json')
    p.add_argument('--reuse', action='store_true',
                   help='with --raw-dir: read saved raw ensembles instead of re-running them')
    p.add_argument('--merge', nargs='+', metavar='JSON',
                   help='with --studies NAME: merge raw ensembles (from tcsc_study NAME --ensemble '
                        '--json, e.g. one per numpy kernel path) and print the claims table to '
                        'stdout (nothing is run)')
    p.add_argument('--json', action='store_true', help='with --merge: print the merged raw instead')
    p.set_defaults(func=_main)
