"""``tcsc_study``: offline studies (no ROS).

Each module of this package that defines ``register(subparsers)`` contributes subcommands; the
subparser it adds sets ``func`` (called with the parsed args, returns the exit code).
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import tcsc_control.study as study_pkg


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
