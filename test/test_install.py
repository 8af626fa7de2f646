"""A plain `pip install .` into an empty venv gives importable packages, data files and console scripts."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _declared_console_scripts() -> list[str]:
    sys.path.insert(0, str(ROOT))
    src = (ROOT / 'setup.py').read_text()
    start = src.index('CONSOLE_SCRIPTS = [')
    block = src[start:src.index(']', start)]
    return [line.split('=')[0].strip().strip("'\"") for line in block.splitlines()[1:] if '=' in line]


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_plain_pip_install_in_empty_venv(tmp_path):
    venv = tmp_path / 'venv'
    subprocess.run([sys.executable, '-m', 'venv', str(venv)], check=True)
    py = venv / 'bin' / 'python'
    src = tmp_path / 'src'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns('.venv', '.git', '*.egg-info', 'build',
                                                               '__pycache__', 'out'))
    env = {k: v for k, v in os.environ.items() if not k.startswith('AMENT')}
    subprocess.run([str(py), '-m', 'pip', 'install', '--quiet', str(src)], check=True, env=env,
                   cwd=tmp_path, timeout=900)
    code = ('import tcsc_sim, tcsc_control, msg_defs, importlib.resources as r;'
            'print(sorted(p.name for p in r.files("tcsc_sim").joinpath("cases").iterdir()'
            ' if p.name.endswith(".yaml")))')
    out = subprocess.run([str(py), '-c', code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, env=env).stdout
    assert 'four_machine.yaml' in out
    scripts = _declared_console_scripts()
    assert scripts
    for name in scripts:
        assert (venv / 'bin' / name).exists(), f'console script {name} not installed'
    share = venv / 'share' / 'tcsc_wac'
    assert (share / 'package.xml').exists()
    assert (venv / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'tcsc_wac').exists()
    assert (share / 'cases' / 'four_machine.yaml').exists()
    assert (share / 'params' / 'ch4_gen3_3c_coordinated.yaml').exists()
    # The installed console scripts run (no ROS needed for the study tool).
    modes = subprocess.run([str(venv / 'bin' / 'tcsc_study'), 'modes', '--json'], check=True,
                           capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120).stdout
    assert '"modes"' in modes
