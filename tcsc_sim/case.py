"""Cases as data: YAML loading, validation and dispatch on the ``model:`` key.

``load_case(name_or_path)`` reads a built-in case (``tcsc_sim/cases/<name>.yaml``, found through
importlib.resources so it works from a plain pip install) or a file, and hands the mapping to the
class registered for its ``model`` in ``MODEL_TYPES`` (imported lazily). Every case class has
``from_dict(data, source)`` (raising CaseError), attributes ``name`` and ``model`` and
``make_simulator(scenario, h_s=1/60, **options)``.

A case file may start from another with ``base_case:`` (its top-level keys replace the base's), or
from PSS/E data with ``psse: {raw: FILE, dyr: FILE}`` (paths relative to the YAML; the file's other
top-level keys, e.g. ``tcscs``, ``stability_region``, ``reference_machine``, overlay the converted
``multimachine_classical`` case, ``tcsc_sim.psse.convert``). ``psse_case_file(raw, dyr)`` writes
such a YAML for a RAW/DYR pair given on a command line, ``with_dynamics(case, dynamics)`` one
that chooses a ``psse:`` case's models (``--dynamics full|classical``).
The models: ``multimachine_classical`` (``tcsc_sim.grid.multimachine_case``, Sec. 2.5 and Appendix B),
``smib_classical`` (Sec. 2.4), ``smib_detailed`` (Sec. 2.2), ``multimachine_detailed`` (Sec. 2.3),
``multimachine_standard`` (a ``psse:`` case with ``dynamics: full``: the DYR standard models,
``tcsc_sim.plants.standard_multimachine``).
This module imports none of them: they import its error type and field parsers.
"""
from __future__ import annotations

import importlib
import importlib.resources
import importlib.util
import math
import os
from typing import Any


class CaseError(ValueError):
    """A case file is malformed or physically inconsistent (the message names the field)."""


MODEL_TYPES: dict[str, str] = {
    'multimachine_classical': 'tcsc_sim.grid.multimachine_case:ClassicalMultimachineCase',
    'smib_classical': 'tcsc_sim.plants.classical_smib:ClassicalSmibCase',
    'smib_detailed': 'tcsc_sim.plants.detailed_smib:DetailedSmibCase',
    'multimachine_detailed': 'tcsc_sim.plants.detailed_multimachine:DetailedMultimachineCase',
    'multimachine_standard': 'tcsc_sim.plants.standard_multimachine:StandardMultimachineCase',
}

#: plants of case data that does not define its own (the multimachine schema is shared by the
#: classical and the detailed plant; naming the plant here keeps the schema free of plant imports)
PLANT_TYPES: dict[str, str] = {
    'multimachine_classical': 'tcsc_sim.plants.classical_multimachine:ClassicalMultimachineSimulator',
    'multimachine_standard': 'tcsc_sim.plants.standard_multimachine:StandardMultimachineSimulator',
}

def builtin_cases() -> list[str]:
    """Names of the YAML cases shipped as package data."""
    root = importlib.resources.files('tcsc_sim') / 'cases'
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith('.yaml'))


def _read_yaml(name_or_path: str, _depth: int = 0) -> tuple[dict, str]:
    import yaml

    text: str | None = None
    source = name_or_path
    root = importlib.resources.files('tcsc_sim') / 'cases'
    candidate = root / f'{name_or_path}.yaml'
    if os.sep not in name_or_path and '/' not in name_or_path and candidate.is_file():
        text = candidate.read_text(encoding='utf-8')
        source = f'builtin:{name_or_path}'
        here = os.fspath(root)
    elif os.path.isfile(name_or_path):
        with open(name_or_path, encoding='utf-8') as fh:
            text = fh.read()
        here = os.path.dirname(os.path.abspath(name_or_path))
    else:
        raise CaseError(f'case {name_or_path!r} is neither a built-in case ({builtin_cases()}) '
                        'nor an existing file')
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CaseError(f'{source}: not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise CaseError(f'{source}: the top level must be a mapping with a "model" key')
    if 'base_case' in data:
        data = _overlay(data, source, os.path.dirname(name_or_path) if source == name_or_path else '',
                        _depth)
    if 'psse' in data:
        data = dict(data)
        data['psse'] = _psse_paths(data['psse'], source, here)
        data.setdefault('name', os.path.splitext(os.path.basename(name_or_path))[0])
    return data, source


def _psse_paths(spec: Any, source: str, here: str) -> dict:
    """``psse: {raw: F, dyr: F}`` with the paths made absolute (relative to the YAML's folder)."""
    _keys(source, 'psse', spec, {'raw', 'dyr'}, {'allow_omissions'})
    out = dict(spec)
    for key in ('raw', 'dyr'):
        val = spec[key]
        if not isinstance(val, str) or not val:
            raise CaseError(f'{source}: psse.{key} must be a file path, got {val!r}')
        path = val if os.path.isabs(val) else os.path.join(here, val)
        if not os.path.isfile(path):
            raise CaseError(f'{source}: psse.{key}: no file {path}')
        out[key] = path
    if not isinstance(spec.get('allow_omissions', False), bool):
        raise CaseError(f'{source}: psse.allow_omissions must be true or false')
    return out


def _from_psse(data: dict, source: str) -> object:
    """The case of a ``psse:`` mapping plus its overlay keys: ``multimachine_classical``, or with
    ``dynamics: full`` the standard-model case (``multimachine_standard``) on the same network.

    ``dynamics`` default: ``full`` when the DYR data hold more than GENCLS
    (``tcsc_sim.psse.convert.default_dynamics``), else ``classical``.
    """
    from tcsc_sim.psse import read_case
    from tcsc_sim.psse.convert import DYNAMICS, classical_multimachine_case, default_dynamics

    spec = data['psse']
    overlay = {k: v for k, v in data.items() if k not in ('psse', 'dynamics')}
    dynamics = data.get('dynamics')
    if dynamics is not None and dynamics not in DYNAMICS:
        raise CaseError(f'{source}: dynamics must be one of {list(DYNAMICS)}, got {dynamics!r}')
    model = overlay.get('model', 'multimachine_classical')
    if model != 'multimachine_classical':
        raise CaseError(f'{source}: model: a psse: case is multimachine_classical (dynamics: '
                        f'full for the standard models), got {model!r}')
    overlay['model'] = model
    pcase = read_case(spec['raw'], spec['dyr'], allow_omissions=spec.get('allow_omissions', False))
    if dynamics is None:
        dynamics = default_dynamics(pcase)
    mm = classical_multimachine_case(pcase, overlay, name=overlay.get('name'), source=source)
    if dynamics == 'classical':
        return mm
    # the standard-model case: the classical case (network, flow, TCSCs: the controllers'
    # design model) whose plant runs the DYR models; bad model data or a set point beyond a
    # limit raise the models' ModelDataError / ModelInitError (file, line, record, field) here
    return case_class('multimachine_standard', source).from_classical(mm, pcase)


def psse_case_file(raw: str, dyr: str, directory: str | None = None) -> str:
    """Write a case YAML ``psse: {raw, dyr}`` for a RAW/DYR pair and return its path.

    The case is named after the RAW file. ``directory`` default: a temporary folder removed at
    interpreter exit. Used by the ``--raw FILE --dyr FILE`` options of the command lines, so that
    a PSS/E case travels as a path like any other case (to worker processes and nodes too).
    """
    import atexit
    import shutil
    import tempfile

    import yaml

    for label, path in (('--raw', raw), ('--dyr', dyr)):
        if not os.path.isfile(path):
            raise CaseError(f'{label}: no file {path}')
    if directory is None:
        directory = tempfile.mkdtemp(prefix='tcsc_psse_')
        atexit.register(shutil.rmtree, directory, True)
    name = os.path.splitext(os.path.basename(raw))[0]
    out = os.path.join(directory, f'{name}.yaml')
    with open(out, 'w', encoding='utf-8') as fh:
        yaml.safe_dump({'name': name, 'psse': {'raw': os.path.abspath(raw),
                                                'dyr': os.path.abspath(dyr)}}, fh)
    return out


def with_dynamics(case: str, dynamics: str | None, directory: str | None = None) -> str:
    """``case`` (a bundled name or a YAML path) with the models of a ``psse:`` case chosen:
    ``full`` (the DYR standard models) or ``classical`` (the classical reduction); ``None`` =
    the case's own, ``case`` unchanged.

    Writes a case YAML ``{base_case: CASE, name, dynamics}`` and returns its path, so that the
    choice travels with the case path (to workers and nodes). ``directory`` default: a temporary
    folder removed at interpreter exit. A case without ``psse:`` data is refused when it is loaded
    (CaseError, ``case_from_dict``); a value other than full/classical here (CaseError).
    """
    if dynamics is None:
        return case
    import atexit
    import shutil
    import tempfile

    import yaml

    from tcsc_sim.psse.convert import DYNAMICS

    if dynamics not in DYNAMICS:
        raise CaseError(f'dynamics must be one of {list(DYNAMICS)}, got {dynamics!r}')
    if directory is None:
        directory = tempfile.mkdtemp(prefix='tcsc_dynamics_')
        atexit.register(shutil.rmtree, directory, True)
    base = os.path.abspath(case) if os.path.isfile(case) else case
    name = os.path.splitext(os.path.basename(case))[0]
    out = os.path.join(directory, f'{name}.dynamics-{dynamics}.yaml')
    with open(out, 'w', encoding='utf-8') as fh:
        yaml.safe_dump({'base_case': base, 'name': name, 'dynamics': dynamics}, fh)
    return out


def _overlay(data: dict, source: str, here: str, depth: int = 0) -> dict:
    """``base_case: NAME_OR_PATH``: the base case's mapping with this file's top-level keys replacing
    the base's (a path is relative to this file). Used for placement and rating variants."""
    base = data['base_case']
    if not isinstance(base, str) or not base:
        raise CaseError(f'{source}: base_case must be a built-in case name or a YAML path, got {base!r}')
    if depth > 4:
        raise CaseError(f'{source}: base_case: more than 4 levels of base cases (a cycle?)')
    path = base if os.path.isabs(base) or not here or not base.endswith('.yaml') else os.path.join(here, base)
    base_data, _ = _read_yaml(path, depth + 1)
    merged = {k: v for k, v in base_data.items() if k != 'base_case'}
    merged.update({k: v for k, v in data.items() if k != 'base_case'})
    return merged


def case_class(model: str, source: str = '<dict>') -> type:
    """The case class registered for ``model`` (lazily imported)."""
    return _registered(MODEL_TYPES, model, source)


def plant_class(model: str, source: str = '<dict>') -> type:
    """The simulator class of a ``model`` whose case data names its plant in ``PLANT_TYPES``."""
    return _registered(PLANT_TYPES, model, source)


def _registered(registry: dict[str, str], model: str, source: str) -> type:
    if model not in registry:
        raise CaseError(f'{source}: model: unknown model {model!r}; known models: '
                        f'{sorted(registry)}')
    module_name, _, attr = registry[model].partition(':')
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name) or exc.name == module_name:
            available = [m for m, target in registry.items()
                         if importlib.util.find_spec(target.partition(':')[0]) is not None]
            raise CaseError(f'{source}: model: {model!r} is registered but its module '
                            f'{module_name} is not installed; available models: {available}') from None
        raise
    try:
        return getattr(module, attr)
    except AttributeError:
        raise CaseError(f'{source}: model: {model!r}: {module_name} has no {attr}') from None


def case_from_dict(data: dict, source: str = '<dict>') -> object:
    if isinstance(data, dict) and 'psse' in data:
        return _from_psse(data, source)
    if isinstance(data, dict) and 'dynamics' in data:
        raise CaseError(f'{source}: dynamics: chooses the models of a psse: case (full: the DYR '
                        f'standard models, classical: the classical reduction); this case has no '
                        f'psse: data')
    if not isinstance(data, dict) or 'model' not in data:
        raise CaseError(f'{source}: model: missing top-level "model" key; known models: '
                        f'{sorted(MODEL_TYPES)}')
    return case_class(data['model'], source).from_dict(data, source)


def load_case(name_or_path: str) -> object:
    """Load a built-in case by name, or a YAML file by path, validated (CaseError on bad input;
    a ``psse:`` case may raise ``tcsc_sim.psse.PsseError``, a ValueError naming file and line)."""
    if not isinstance(name_or_path, str):
        return name_or_path
    data, source = _read_yaml(name_or_path)
    return case_from_dict(data, source)


# --------------------------------------------------------------------------------------------
# Validation helpers

def _num(source: str, where: str, value: Any, *, positive: bool = False,
         nonneg: bool = False) -> float:
    if isinstance(value, bool):
        raise CaseError(f'{source}: {where} must be a number, got {value!r}')
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise CaseError(f'{source}: {where} must be a number, got {value!r}') from None
    if not math.isfinite(v):
        raise CaseError(f'{source}: {where} must be finite, got {value!r}')
    if positive and v <= 0:
        raise CaseError(f'{source}: {where} must be > 0, got {v}')
    if nonneg and v < 0:
        raise CaseError(f'{source}: {where} must be >= 0, got {v}')
    return v


def _int(source: str, where: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise CaseError(f'{source}: {where} must be an integer, got {value!r}')
    return int(value)


def _keys(source: str, where: str, d: Any, required: set[str], optional: set[str]) -> dict:
    if not isinstance(d, dict):
        raise CaseError(f'{source}: {where} must be a mapping, got {d!r}')
    missing = required - set(d)
    if missing:
        raise CaseError(f'{source}: {where}: missing field(s) {sorted(missing)}')
    extra = set(d) - required - optional
    if extra:
        raise CaseError(f'{source}: {where}: unknown field(s) {sorted(extra)}; allowed: '
                        f'{sorted(required | optional)}')
    return d


def _list(source: str, where: str, value: Any, *, allow_empty: bool = False) -> list:
    if value is None and allow_empty:
        return []
    if not isinstance(value, list) or (not value and not allow_empty):
        raise CaseError(f'{source}: {where} must be a non-empty list')
    return value
