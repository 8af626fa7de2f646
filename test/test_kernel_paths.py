"""The numpy kernel paths that CI reruns the claims under are real: the environment variable
disables the features it names, and the arithmetic the controllers use rounds differently there."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from tcsc_sim.routines.ensemble import kernel_path

AVX2 = 'X86_V4 AVX512_ICL AVX512_SPR'
BASELINE = 'X86_V3 X86_V4 AVX512_ICL AVX512_SPR'

_PROBE = '''
import json, numpy as np
from tcsc_sim.routines.ensemble import kernel_path
x = np.random.default_rng(3).normal(size=1003)
z = (x + 1j) * (x[::-1] - 2j)           # complex multiply: FMA-contracted in the AVX2 loops
print(json.dumps({"path": kernel_path(), "bits": z.tobytes().hex()}))
'''


def _probe(disabled: str | None) -> dict:
    env = dict(os.environ)
    env.pop('NPY_DISABLE_CPU_FEATURES', None)
    if disabled:
        env['NPY_DISABLE_CPU_FEATURES'] = disabled
    out = subprocess.run([sys.executable, '-c', _PROBE], capture_output=True, text=True, env=env,
                         check=True, timeout=60).stdout
    return json.loads(out)


def test_restricted_paths_disable_what_they_name():
    default, avx2, base = _probe(None), _probe(AVX2), _probe(BASELINE)
    assert avx2['path']['avx512'] == [] and avx2['path']['level'] != 'X86_V4'
    assert base['path']['level'] in ('X86_V2', 'baseline')
    assert base['path']['disabled'] == BASELINE
    if default['path']['level'] in ('X86_V3', 'X86_V4'):
        # the baseline path really rounds differently from this machine's default
        assert base['bits'] != default['bits']
    if default['path']['avx512']:
        assert avx2['path']['level'] == 'X86_V3'


def test_kernel_path_of_this_process():
    p = kernel_path()
    assert p['level'] in ('baseline', 'X86_V2', 'X86_V3', 'X86_V4')
    assert p['disabled'] == os.environ.get('NPY_DISABLE_CPU_FEATURES', '')
    if 'X86_V3' in p['disabled'].split():
        assert p['level'] in ('baseline', 'X86_V2')
