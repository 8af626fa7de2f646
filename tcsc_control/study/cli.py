"""``tcsc_study``: offline studies (no ROS).

Each module of this package that defines ``register(subparsers)`` contributes subcommands; the
subparser it adds sets ``func`` (called with the parsed args, returns the exit code). A study
registers through ``add_study``: it declares its own arguments and its run function, and gets the
common ``--json``, ``--ensemble`` (its round-off ensemble, printed as its claims table or, with
``--json``, as the raw runs ``tcsc_study results`` merges) and ``--case`` with its PSS/E alternative
``--raw FILE --dyr FILE`` (the study then sees ``args.case`` = the path of a case YAML that names
the two files, ``tcsc_sim.case.psse_case_file``).
"""
from __future__ import annotations

import argparse
import functools
import importlib
import json
import pkgutil
import sys
from typing import Callable

import tcsc_control.study as study_pkg

ENSEMBLE_HELP = ('run the round-off ensemble (tcsc_sim.routines.ensemble.ROUND_OFF) and print the claims '
                 'table (markdown); with --json the raw per-member results')


def add_study(subparsers, name: str, *, help: str, doc: str,
              run: Callable[[argparse.Namespace], int] | None = None,
              ensemble: Callable[[argparse.Namespace], dict] | None = None,
              markdown: Callable[[dict], str] | None = None,
              check: Callable[[argparse.Namespace], int | None] | None = None,
              errors: tuple[type[BaseException], ...] = (),
              case: tuple[str, str] | None = None,
              json_help: str = 'print one JSON object',
              ensemble_help: str = ENSEMBLE_HELP) -> argparse.ArgumentParser:
    """Add the subcommand ``name`` of a study and return its parser (for the study's own arguments).

    Parameters
    ----------
    subparsers
        The ``tcsc_study`` subparsers (the argument of ``register``).
    name, help, doc : str
        Subcommand name, one-line help; its description is the first line of ``doc``.
    run : callable, optional
        ``run(args) -> exit code``: the study without ``--ensemble``. None: the study is its
        ensemble (``--ensemble`` is then accepted and changes nothing).
    ensemble : callable, optional
        ``ensemble(args) -> raw``: the raw round-off ensemble (JSON-ready, leaves aligned with the
        members, as ``tcsc_sim.routines.ensemble.merge_runs`` wants). Given: ``--ensemble`` is added.
    markdown : callable, optional
        ``markdown(raw) -> str``: the claims table of a raw ensemble (required with ``ensemble``).
    check : callable, optional
        ``check(args) -> exit code or None``: argument validation run first (a code ends the run).
    errors : tuple of exception types
        Raised by ``run`` or ``ensemble``: printed as ``tcsc_study NAME: error: ...``, exit 2.
    case : (default, help), optional
        Adds ``--case`` with that default and help, and ``--raw FILE --dyr FILE`` (a PSS/E case
        instead; malformed files end the run with exit code 2 and a message naming file and line).
    json_help, ensemble_help : str
        Help texts of ``--json`` and ``--ensemble``.
    """
    if ensemble is not None and markdown is None:
        raise ValueError(f'study {name!r}: an ensemble needs its markdown function')
    p = subparsers.add_parser(name, help=help, description=doc.splitlines()[0])
    p.add_argument('--json', action='store_true', help=json_help)
    if case is not None:
        from tcsc_control.study.sim_commands import add_case_arguments

        add_case_arguments(p, case[0], case[1])
    if ensemble is not None:
        p.add_argument('--ensemble', action='store_true', help=ensemble_help)
    p.set_defaults(func=functools.partial(_dispatch, name, run, ensemble, markdown, check, errors))
    return p


def print_result(result: dict, as_json: bool, text: Callable[[dict], str],
                 figures_dir: str | None = None, **json_options) -> None:
    """What a study prints: ``result`` as one JSON object (``json_options`` go to ``json.dumps``),
    or ``text(result)`` and where its figures went."""
    if as_json:
        print(json.dumps(result, **json_options))
    else:
        print(text(result))
        if figures_dir:
            print(f'figures in {figures_dir}/')


def _resolve_case(name: str, args: argparse.Namespace) -> int | None:
    """``args.case`` from ``--case`` or ``--raw``/``--dyr``, the PSS/E files read once up front
    so that a malformed file is a message (file, line, what is wrong) and exit code 2."""
    if not hasattr(args, '_default_case'):
        return None
    from tcsc_control.study.sim_commands import UsageError, case_argument
    from tcsc_sim.case import CaseError, load_case

    try:
        dynamics = getattr(args, 'dynamics', None)
        args.case = case_argument(args)
        if getattr(args, 'raw', None) is not None or dynamics is not None:
            load_case(args.case)
    except (UsageError, CaseError, ValueError) as exc:
        print(f'tcsc_study {name}: error: {exc}', file=sys.stderr)
        return 2
    return None


def _dispatch(name, run, ensemble, markdown, check, errors, args: argparse.Namespace) -> int:
    code = _resolve_case(name, args)
    if code is not None:
        return code
    if check is not None:
        code = check(args)
        if code is not None:
            return code
    try:
        if ensemble is not None and (run is None or args.ensemble):
            from tcsc_control.study.results import print_ensemble

            print_ensemble(ensemble(args), markdown, args.json)
            return 0
        return int(run(args) or 0)
    except errors as exc:
        print(f'tcsc_study {name}: error: {exc}', file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='tcsc_study', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True)
    for info in sorted(pkgutil.iter_modules(study_pkg.__path__), key=lambda m: m.name):
        if info.name == 'cli' or info.name.startswith('_'):
            continue
        module = importlib.import_module(f'{study_pkg.__name__}.{info.name}')
        register = getattr(module, 'register', None)
        if register is not None:
            register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
