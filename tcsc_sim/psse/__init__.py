"""PSS/E file layer: RAW (v32/v33) and DYR (GENCLS/GENROU) reading and writing.

``read_case(raw, dyr)`` reads a RAW file and its DYR file into a frozen
:class:`~tcsc_sim.psse.model.PsseCase` (checking that generators and machine models match);
:mod:`tcsc_sim.psse.convert` holds the conversion conventions onto the system base and
:mod:`tcsc_sim.psse.writer` writes v33 RAW / DYR. Bundled benchmark data live in
``tcsc_sim/cases/psse`` (:func:`builtin_path`). See ``docs/psse-import.md``.
"""
from __future__ import annotations

import importlib.resources
import os

from tcsc_sim.psse.dyr import DyrData, combine, parse_dyr, read_dyr
from tcsc_sim.psse.errors import (PsseConsistencyError, PsseError, PsseFormatError,
                                  PsseUnsupportedError)
from tcsc_sim.psse.model import (Branch, Bus, CaseIdentification, FixedShunt, Gencls, Generator,
                                 Genrou, Load, Omission, PsseCase, Transformer)
from tcsc_sim.psse.raw import parse_raw, read_raw
from tcsc_sim.psse.writer import dyr_text, raw_text, write_dyr, write_raw

__all__ = ['read_case', 'parse_case', 'builtin_path', 'read_raw', 'parse_raw', 'read_dyr',
           'parse_dyr', 'combine', 'raw_text', 'dyr_text', 'write_raw', 'write_dyr', 'DyrData',
           'PsseError', 'PsseFormatError', 'PsseUnsupportedError', 'PsseConsistencyError',
           'PsseCase', 'CaseIdentification', 'Bus', 'Load', 'FixedShunt', 'Generator', 'Branch',
           'Transformer', 'Gencls', 'Genrou', 'Omission']


def read_case(raw: str | os.PathLike, dyr: str | os.PathLike | None = None, *,
              allow_omissions: bool = False) -> PsseCase:
    """Read a RAW file and (optionally) its DYR file.

    Parameters
    ----------
    raw, dyr : path
        The PSS/E v32/v33 RAW file and the DYR file (None: no dynamic data).
    allow_omissions : bool
        List unsupported record kinds / models in ``PsseCase.omissions`` instead of raising.

    Raises
    ------
    PsseFormatError, PsseUnsupportedError, PsseConsistencyError
    """
    case = read_raw(raw, allow_omissions=allow_omissions)
    if dyr is None:
        return case
    return combine(case, read_dyr(dyr, allow_omissions=allow_omissions))


def parse_case(raw_text_: str, dyr_text_: str | None = None, *, raw_file: str = '<raw>',
               dyr_file: str = '<dyr>', allow_omissions: bool = False) -> PsseCase:
    """:func:`read_case` on texts instead of files."""
    case = parse_raw(raw_text_, raw_file, allow_omissions=allow_omissions)
    if dyr_text_ is None:
        return case
    return combine(case, parse_dyr(dyr_text_, dyr_file, allow_omissions=allow_omissions))


def builtin_path(name: str, ext: str) -> str:
    """Path of a bundled file ``tcsc_sim/cases/psse/<name>.<ext>`` (``ext`` 'raw' or 'dyr')."""
    p = importlib.resources.files('tcsc_sim') / 'cases' / 'psse' / f'{name}.{ext}'
    if not p.is_file():
        raise FileNotFoundError(f'no bundled PSS/E file {name}.{ext}')
    return os.fspath(p)
