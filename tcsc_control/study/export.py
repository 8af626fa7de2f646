"""``tcsc_study export``: a classical multimachine case as PSS/E v33 RAW + GENCLS DYR files.

Any ``multimachine_classical`` case (the four-machine one included, or one read from PSS/E) is
written so that another PSS/E-reading tool loads it to the same power flow: the case's
initialization voltages become the RAW set-points (VS, PG, the swing angle) and the loads of the
buses without a generator the power the network draws there
(:func:`tcsc_sim.psse.convert.psse_from_case`). MBASE = SBASE = 100 MVA, GENCLS H = M/2, D, and
ZSORCE = j x'd. Reading the files back (``--raw/--dyr`` of the other subcommands) reproduces the
Ybus, E, Pm, M, D and x'd (tested to 1e-9). TCSCs and the stability region are not PSS/E data and
are not written (a case YAML with ``psse:`` adds them back).
"""
from __future__ import annotations

import json
import sys

DEFAULT_CASE = 'four_machine'


def cmd_export(args) -> int:
    from tcsc_sim.case import CaseError, load_case
    from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
    from tcsc_sim.psse import write_dyr, write_raw
    from tcsc_sim.psse.convert import psse_from_case

    try:
        case = load_case(args.case)
        case = getattr(case, 'network', case)      # a detailed case: the network it runs on
        if not isinstance(case, ClassicalMultimachineCase):
            raise CaseError(f'export needs a multimachine_classical case; {case.name!r} is '
                            f'{getattr(case, "model", type(case).__name__)}')
        pc = psse_from_case(case)
        write_raw(pc, args.raw)
        write_dyr(pc, args.dyr)
    except (ValueError, OSError) as exc:
        print(f'tcsc_study export: error: {exc}', file=sys.stderr)
        return 2
    payload = {'case': case.name, 'raw': args.raw, 'dyr': args.dyr, 'buses': len(pc.buses),
               'branches': len(pc.branches), 'transformers': len(pc.transformers),
               'generators': len(pc.generators), 'loads': len(pc.loads),
               'fixed_shunts': len(pc.shunts), 'not_written': ['tcscs', 'stability_region']}
    if args.json:
        print(json.dumps(payload))
    else:
        print(f'{case.name}: wrote {args.raw} (PSS/E v33: {payload["buses"]} buses, '
              f'{payload["branches"]} branches, {payload["transformers"]} transformers, '
              f'{payload["generators"]} generators) and {args.dyr} (GENCLS); TCSCs and the '
              'stability region are not PSS/E data and were not written')
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser('export', help='write a classical multimachine case as PSS/E v33 '
                                             'RAW + GENCLS DYR',
                              description=__doc__.splitlines()[0])
    p.add_argument('--case', default=DEFAULT_CASE,
                   help=f'built-in case name or YAML path (default {DEFAULT_CASE})')
    p.add_argument('--raw', required=True, metavar='OUT.raw', help='RAW file to write')
    p.add_argument('--dyr', required=True, metavar='OUT.dyr', help='DYR file to write')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.set_defaults(func=cmd_export)
