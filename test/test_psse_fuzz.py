"""Property-based fuzzing of the PSS/E readers: any edit of a real RAW/DYR file either reads or
raises a PsseError (file, line, field) — never another exception."""
from __future__ import annotations

import importlib.resources

import pytest

hypothesis = pytest.importorskip('hypothesis')
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from tcsc_sim.psse.dyr import parse_dyr  # noqa: E402
from tcsc_sim.psse.errors import PsseError  # noqa: E402
from tcsc_sim.psse.raw import parse_raw  # noqa: E402

_DIR = importlib.resources.files('tcsc_sim') / 'cases' / 'psse'
RAW = (_DIR / 'kundur_two_area.raw').read_text()
DYR = (_DIR / 'kundur_two_area.dyr').read_text()
# derandomized: CI explores the same examples as the developer's run
FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])
JUNK = st.sampled_from(['', ',', ' ', '/', "'", '0', '-1', 'nan', 'inf', '1e999', 'x', '9999', 'Q', '\n'])


def _edit(text: str, data) -> str:
    lines = text.splitlines()
    i = data.draw(st.integers(0, len(lines) - 1))
    kind = data.draw(st.sampled_from(['drop', 'dup', 'truncate', 'insert']))
    line = lines[i]
    if kind == 'drop':
        del lines[i]
    elif kind == 'dup':
        lines.insert(i, line)
    elif kind == 'truncate':
        lines[i] = line[:data.draw(st.integers(0, len(line)))]
    else:
        j = data.draw(st.integers(0, len(line)))
        lines[i] = line[:j] + data.draw(JUNK) + line[j:]
    return '\n'.join(lines) + '\n'


@FUZZ
@given(st.data())
def test_edited_raw_reads_or_raises_a_psse_error(data):
    text = _edit(RAW, data)
    try:
        parse_raw(text, 'fuzz.raw')
    except PsseError as exc:
        assert 'fuzz.raw' in str(exc)


@FUZZ
@given(st.data())
def test_edited_dyr_reads_or_raises_a_psse_error(data):
    text = _edit(DYR, data)
    try:
        parse_dyr(text, 'fuzz.dyr')
    except PsseError as exc:
        assert 'fuzz.dyr' in str(exc)
