"""Exceptions and the free-format tokenizer shared by the RAW and DYR readers.

PSS/E "Program Operation Manual", *Power Flow Raw Data File Contents* (v33, section 5.2.1) and the
*Dynamics Data File* description: data items are separated by commas or blanks, character items
are enclosed in single (or double) quotes, a comma followed by a comma (blanks between allowed)
leaves that item at its default, and a slash ``/`` ends the data of a record: what follows it is
a comment (RAW) or, in a DYR file, ends the record.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ['PsseError', 'PsseFormatError', 'PsseUnsupportedError', 'PsseConsistencyError',
           'Token', 'tokenize']


class PsseError(ValueError):
    """Base class of every error raised by :mod:`tcsc_sim.psse`."""


class PsseFormatError(PsseError):
    """Malformed PSS/E input.

    Parameters
    ----------
    file : str
        The file (path or label) that holds the record.
    line : int
        1-based line number of the offending record (or field).
    field : str
        The PSS/E name of the field (``'I'``, ``'X'``, ``'CZ'``...), or a description of the
        syntactic element (``'record'``, ``'section terminator'``).
    message : str
        What is wrong and what is allowed.
    """

    def __init__(self, file: str, line: int, field: str, message: str) -> None:
        self.file = file
        self.line = line
        self.field = field
        self.message = message
        super().__init__(f'{file}:{line}: field {field}: {message}')

    def __reduce__(self):  # picklable with its four arguments
        return (self.__class__, (self.file, self.line, self.field, self.message))


class PsseUnsupportedError(PsseFormatError):
    """A record kind (RAW section) or dynamic model this reader does not support.

    ``kind`` names it (``'three-winding transformer'``, ``'switched shunt'``, ``'GENSAL'``...).
    Pass ``allow_omissions=True`` to the reader to get it listed in ``PsseCase.omissions``
    instead.
    """

    def __init__(self, file: str, line: int, kind: str, message: str = '') -> None:
        self.kind = kind
        text = (f'{kind} records are not supported by tcsc_sim.psse'
                + (f' ({message})' if message else '')
                + '; pass allow_omissions=True to read the file without them (listed in '
                  'PsseCase.omissions)')
        super().__init__(file, line, 'record', text)
        self.message = message

    def __reduce__(self):
        return (self.__class__, (self.file, self.line, self.kind, self.message))


class PsseConsistencyError(PsseFormatError):
    """RAW and DYR data that do not match (a generator without a machine model, a machine model
    for a generator that does not exist, two machine models for one generator)."""


@dataclass(frozen=True)
class Token:
    """One data item of a record: its text, whether it was quoted, and its 1-based line."""

    text: str
    quoted: bool
    line: int


def tokenize(text: str, file: str, line: int, stop_at_slash: bool = True
             ) -> tuple[list[Token | None], bool]:
    """Split one line into data items.

    Parameters
    ----------
    text : str
        The line (without its newline).
    file, line : str, int
        Where it comes from (for error messages and the tokens' ``line``).
    stop_at_slash : bool
        Kept for symmetry; a ``/`` outside quotes always ends the data of the line.

    Returns
    -------
    tokens : list of Token or None
        ``None`` stands for an item left empty between two commas (its default applies).
    slash : bool
        Whether the line's data ended at a ``/`` (the DYR record terminator).
    """
    tokens: list[Token | None] = []
    i, n = 0, len(text)
    expect_item = True      # at the start and after a comma, an item may be left empty
    slash = False
    while i < n:
        c = text[i]
        if c in ' \t\r\f\v':
            i += 1
        elif c == ',':
            if expect_item:
                tokens.append(None)
            expect_item = True
            i += 1
        elif c == '/':
            slash = True
            break
        elif c in '\'"':
            j = text.find(c, i + 1)
            if j < 0:
                raise PsseFormatError(file, line, f'item {len(tokens) + 1}',
                                      f'unterminated quoted string {text[i:]!r}: a character item '
                                      f'is enclosed in matching {c} quotes')
            tokens.append(Token(text[i + 1:j], True, line))
            expect_item = False
            i = j + 1
        else:
            j = i
            while j < n and text[j] not in ' \t\r\f\v,/\'"':
                j += 1
            tokens.append(Token(text[i:j], False, line))
            expect_item = False
            i = j
    return tokens, slash


def parse_int(tok: Token, file: str, field: str, allowed: str = 'an integer') -> int:
    """An integer item (no quotes, no decimal point), else :class:`PsseFormatError`."""
    s = tok.text.strip()
    if tok.quoted:
        raise PsseFormatError(file, tok.line, field,
                              f'{tok.text!r} is quoted; {allowed} (unquoted) is allowed here'
                              + (' (extended bus names are not supported)' if 'bus' in allowed
                                 else ''))
    try:
        return int(s)
    except ValueError:
        raise PsseFormatError(file, tok.line, field,
                              f'{s!r} is not an integer; {allowed} is allowed here') from None


def parse_float(tok: Token, file: str, field: str) -> float:
    """A finite real item (Fortran ``D`` exponents accepted), else :class:`PsseFormatError`."""
    s = tok.text.strip()
    if tok.quoted:
        raise PsseFormatError(file, tok.line, field,
                              f'{tok.text!r} is quoted; a number (unquoted) is allowed here')
    try:
        v = float(s.replace('D', 'E').replace('d', 'e'))
    except ValueError:
        raise PsseFormatError(file, tok.line, field,
                              f'{s!r} is not a number; a finite real number is allowed here'
                              ) from None
    if not math.isfinite(v) or s.lower().lstrip('+-') in ('inf', 'infinity', 'nan'):
        raise PsseFormatError(file, tok.line, field,
                              f'{s!r} is not finite; a finite real number is allowed here')
    return v
