"""``tcsc_study results``: kernel paths detected, per-path runs merged before verdicts."""
from __future__ import annotations

from tcsc_control.study import results
from tcsc_control.study.cli import main


def test_distinct_paths_keep_one_setting_per_kernel_level():
    paths = results.distinct_paths()
    levels = [results.kernel_level(p) for p in paths]
    assert paths[0] == '' and len(set(levels)) == len(levels)
    assert results.kernel_level(results.KERNEL_PATHS[-1]) in ('X86_V2', 'baseline')


def test_regenerate_merges_the_paths_before_judging(monkeypatch):
    """Two kernel paths that disagree make a delay margin fragile in the merged document."""
    def fake(study, disabled, extra_args):
        ok = disabled == ''
        return {'members': ['nominal'], 'kernel_path': {'level': 'X86_V3' if ok else 'X86_V2'},
                'runs': {'margins': {'nmpc': {'gen2_20cyc': {'0': [True], '1': [ok]}}},
                         'stc_loss_10pct': {'0': [True]}}}

    monkeypatch.setattr(results, 'run_paths',
                        lambda study, paths, extra=(): [fake(study, p, extra) for p in paths])
    monkeypatch.setattr(results, 'kernel_level', lambda p: 'X86_V3' if p == '' else 'X86_V2')
    text = results.regenerate(['delay'], paths=['', results.KERNEL_PATHS[-1]])
    assert text.startswith('# Results over round-off ensembles (generated)')
    assert 'numpy kernel paths: X86_V3 (default), X86_V2' in text
    assert '| nmpc | gen2_20cyc | 0 / 0.5 / 1 (sweep end reached) | **fragile** |' in text


def test_unknown_study_is_refused(capsys):
    assert main(['results', '--studies', 'chapter9']) == 2
    assert "unknown study ['chapter9']" in capsys.readouterr().err


def test_print_ensemble_writes_finite_json_or_markdown():
    import io
    import json

    buf = io.StringIO()
    results.print_ensemble({'runs': {'x': [1.0, float('nan'), float('inf')]}}, str, True, file=buf)
    assert json.loads(buf.getvalue()) == {'runs': {'x': [1.0, None, None]}}
    buf = io.StringIO()
    results.print_ensemble({'a': 1}, lambda raw: '## table', False, file=buf)
    assert buf.getvalue() == '## table\n'


def test_a_corrupt_saved_ensemble_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(results, 'distinct_paths', lambda paths=results.KERNEL_PATHS: [''])
    monkeypatch.setattr(results, 'kernel_level', lambda p: 'X86_V3')
    (tmp_path / 'delay.X86_V3.json').write_text('{not json')
    rc = main(['results', '--studies', 'delay', '--raw-dir', str(tmp_path), '--reuse',
               '--out', str(tmp_path / 'r.md')])
    assert rc == 1 and 'cannot reuse' in capsys.readouterr().err
