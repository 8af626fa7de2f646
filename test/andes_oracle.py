"""Run ANDES (the reference simulator of test_standard_vs_andes.py) on a RAW + DYR pair.

Runs in ANDES's own interpreter (a venv outside the project's; ANDES is a test oracle, not a
dependency), so it imports nothing from the project. Usage::

    $TCSC_WAC_ANDES_PYTHON test/andes_oracle.py spec.json out.json
    $TCSC_WAC_ANDES_PYTHON test/andes_oracle.py --sheets kundur/kundur_sexs.xlsx:SEXS,GENROU ...

(the second prints, as JSON ``{case: {sheet: rows}}``, the named sheets of ANDES's own xlsx
cases: the data of models its DYR files do not use, e.g. SEXS and IEEEST, for the test to write
DYR records from).

``spec.json``: ``{"raw", "dyr", "t_end", "h", "faults": [{"bus", "tf", "tc", "xf", "rf"}],
"trips": [{"from", "to", "ckt", "t"}], "tol", "rename": {"EXDC2": "ESDC2A"}, "psse_swing": true,
"powerflow_only": false}`` (``powerflow_only``: stop after the power flow; ``out.json`` then has
only ``pflow``, ``version`` and ``devices``).

Two options bring ANDES's definitions to PSS/E's where ANDES's model of the same name differs:

* ``rename``: run a DYR model as another ANDES model with the same CONs (ANDES's EXDC2 has
  constant VR limits and multiplies EFD by speed; its ESDC2A is the IEEE DC2A of PSS/E's EXDC2:
  limits VRMAX*ETERM, VRMIN*ETERM, no speed multiplier, the same 16 CONs in the same order);
* ``psse_swing``: PSS/E's swing equation is ``2H dw/dt = (PMECH - D dw)/(1 + dw) - Te`` (PMECH a
  power), ANDES's ``M dw/dt = TM - Te - D dw`` (a torque); adding PMECH0 to ANDES's D makes
  ANDES's the linearization of PSS/E's in dw (residual ``(PMECH - PMECH0) dw`` and ``dw^2`` terms). ``out.json``: ``{"t": [...], "delta": {"BUS": [...]}
(rotor angles, rad, of the GENROU / GENCLS machine at each bus), "omega", "vf" (field voltage),
"tm" (mechanical torque), "v" (terminal voltage): {...}, "pflow": {"BUS": [|V| p.u., angle rad]}
(the solved power flow), "version", "devices": {MODEL: count}, "limits": {MODEL: {BLOCK:
[lower, upper]}}}``; ``limits`` names the bound each exciter's anti-windup limiter enforces (ANDES
2.0.0's IEEEX1 declares the bounds VRMAX*v but its limiter keeps the constant VRMAX, VRMIN).

Loads are made constant-impedance in the simulation (``PQ.config``: p2z = q2z = 1, and no
voltage-dependent PQ -> Z switching during the power flow), the integration is ANDES's implicit
trapezoid at the fixed step ``h`` with Newton tolerance ``tol``.
"""
from __future__ import annotations

import json
import os
import re
import sys


def _line_index(ss, bus1: int, bus2: int, ckt: str) -> str:
    """ANDES's Line idx of circuit ``ckt`` between two buses (RAW circuits keep their RAW order)."""
    found = []
    for idx, b1, b2 in zip(ss.Line.idx.v, ss.Line.bus1.v, ss.Line.bus2.v):
        if {int(b1), int(b2)} == {bus1, bus2}:
            found.append(idx)
    k = int(ckt) - 1
    if not 0 <= k < len(found):
        raise SystemExit(f'andes_oracle: no circuit {ckt} between buses {bus1} and {bus2} '
                         f'(ANDES lines there: {found})')
    return found[k]


def sheets(case: str, names: list[str]) -> dict:
    """The named sheets of ANDES's xlsx case ``case`` (as ``andes.get_case`` finds it), as rows."""
    import andes
    import pandas as pd

    book = pd.read_excel(andes.get_case(case), sheet_name=None)
    missing = [n for n in names if n not in book]
    if missing:
        raise SystemExit(f'andes_oracle: {case} has no sheet {missing} (sheets: {list(book)})')
    return {n: json.loads(book[n].to_json(orient='records')) for n in names}


def limiter_bounds(ss) -> dict:
    """{model: {block: [lower, upper]}}: the bounds each exciter's anti-windup limiter reads."""
    from andes.core.block import LagAntiWindup

    out = {}
    for name in ss.Exciter.models:
        model = getattr(ss, name)
        if not model.n:
            continue
        out[name] = {b.name: [b.lim.lower.name, b.lim.upper.name]
                     for b in model.blocks.values() if isinstance(b, LagAntiWindup)}
    return out


def devices(ss) -> dict:
    """{model: number of devices} of the machine, exciter, governor and stabilizer models used."""
    return {name: int(model.n) for group in ('SynGen', 'Exciter', 'TurbineGov', 'PSS')
            for name, model in getattr(ss, group).models.items() if model.n}


def main(spec_path: str, out_path: str) -> None:
    import andes

    andes.config_logger(stream_level=40)
    with open(spec_path, encoding='utf-8') as fh:
        spec = json.load(fh)
    dyr = spec['dyr']
    if spec.get('rename'):
        with open(dyr, encoding='utf-8') as fh:
            text = fh.read()
        for old, new in spec['rename'].items():
            text = re.sub(rf"'\s*{re.escape(old)}\s*'", f"'{new}'", text)
        dyr = os.path.join(os.path.dirname(os.path.abspath(out_path)), 'andes_renamed.dyr')
        with open(dyr, 'w', encoding='utf-8') as fh:
            fh.write(text)
    ss = andes.load(spec['raw'], addfile=dyr, setup=False, no_output=True,
                    default_config=True)
    for f in spec.get('faults', []):
        ss.add('Fault', {'bus': int(f['bus']), 'tf': float(f['tf']), 'tc': float(f['tc']),
                         'xf': float(f.get('xf', 1e-4)), 'rf': float(f.get('rf', 0.0))})
    trips = spec.get('trips', [])
    if trips:
        # the Line idx exist only after the data are read; add the toggles before setup
        for tr in trips:
            ss.add('Toggle', {'model': 'Line', 'dev': _line_index(ss, tr['from'], tr['to'],
                                                                  str(tr['ckt'])),
                              't': float(tr['t'])})
    ss.setup()
    ss.PQ.config.p2p, ss.PQ.config.p2i, ss.PQ.config.p2z = 0.0, 0.0, 1.0
    ss.PQ.config.q2q, ss.PQ.config.q2i, ss.PQ.config.q2z = 0.0, 0.0, 1.0
    ss.PQ.config.pq2z = 0
    ss.PFlow.config.tol = 1e-12
    if not ss.PFlow.run():
        raise SystemExit('andes_oracle: ANDES power flow did not converge')
    pflow = {str(int(b)): [float(v), float(a)]
             for b, v, a in zip(ss.Bus.idx.v, ss.Bus.v.v, ss.Bus.a.v)}
    if spec.get('powerflow_only'):
        with open(out_path, 'w', encoding='utf-8') as fh:
            json.dump({'pflow': pflow, 'version': andes.__version__, 'devices': devices(ss)}, fh)
        return
    ss.TDS.config.tf = float(spec['t_end'])
    ss.TDS.config.tstep = float(spec['h'])
    ss.TDS.config.fixt = 1
    ss.TDS.config.shrinkt = 0
    ss.TDS.config.tol = float(spec.get('tol', 1e-10))
    ss.TDS.config.no_tqdm = 1
    ss.TDS.init()
    if spec.get('psse_swing'):
        for model in (ss.GENROU, ss.GENCLS):
            if model.n:
                model.set('D', list(model.idx.v), list(model.D.v + model.tm0.v))
    ss.TDS.run()
    if ss.exit_code != 0:
        raise SystemExit(f'andes_oracle: ANDES time-domain simulation failed (exit code '
                         f'{ss.exit_code})')
    ts = ss.dae.ts
    out = {'t': [float(x) for x in ts.t], 'delta': {}, 'omega': {}, 'vf': {}, 'tm': {}, 'v': {},
           'version': andes.__version__, 'limits': limiter_bounds(ss),
           'devices': devices(ss), 'pflow': pflow}
    for model in (ss.GENROU, ss.GENCLS):
        for k, bus in enumerate(model.bus.v):
            key = str(int(bus))
            out['delta'][key] = [float(x) for x in ts.x[:, model.delta.a[k]]]
            out['omega'][key] = [float(x) for x in ts.x[:, model.omega.a[k]]]
            out['vf'][key] = [float(x) for x in ts.y[:, model.vf.a[k]]]
            out['tm'][key] = [float(x) for x in ts.y[:, model.tm.a[k]]]
            out['v'][key] = [float(x) for x in ts.y[:, model.v.a[k]]]
    with open(out_path, 'w', encoding='utf-8') as fh:
        json.dump(out, fh)


if __name__ == '__main__':
    if len(sys.argv) >= 3 and sys.argv[1] == '--sheets':
        print(json.dumps({arg.partition(':')[0]: sheets(arg.partition(':')[0],
                                                        arg.partition(':')[2].split(','))
                          for arg in sys.argv[2:]}))
    elif len(sys.argv) == 3:
        main(sys.argv[1], sys.argv[2])
    else:
        raise SystemExit('usage: andes_oracle.py spec.json out.json | '
                         'andes_oracle.py --sheets CASE.xlsx:SHEET,SHEET ...')
