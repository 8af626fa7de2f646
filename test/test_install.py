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
    subprocess.run([str(py), '-m', 'pip', 'install', '--quiet', '--upgrade', 'pip'], env=env,
                   cwd=tmp_path, timeout=300)
    install = subprocess.run([str(py), '-m', 'pip', 'install', str(src)], env=env, cwd=tmp_path,
                             capture_output=True, text=True, timeout=900)
    assert install.returncode == 0, install.stdout[-3000:] + install.stderr[-3000:]
    # no setuptools warning from the project's own metadata
    log = install.stdout + install.stderr
    for warning in ('Unknown distribution option', 'SetuptoolsDeprecationWarning',
                    'SetuptoolsWarning'):
        assert warning not in log, warning
    code = ('import tcsc_sim, tcsc_control, tcsc_ros, msg_defs, importlib.resources as r;'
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
    for name in ('kundur_two_area.raw', 'kundur_two_area.dyr', 'ieee39.raw', 'ieee39.dyr'):
        assert (share / 'cases' / 'psse' / name).exists(), name
    code = ('import importlib.resources as r; d = r.files("tcsc_sim").joinpath("cases", "psse");'
            'print(sorted(p.name for p in d.iterdir()))')
    out = subprocess.run([str(py), '-c', code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, env=env).stdout
    assert 'ieee39.raw' in out and 'kundur_two_area.dyr' in out
    # The installed console scripts run (no ROS needed for the study tool).
    modes = subprocess.run([str(venv / 'bin' / 'tcsc_study'), 'modes', '--json'], check=True,
                           capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120).stdout
    assert '"modes"' in modes


def test_requirements_files_are_pip_requirements_and_pin_once():
    """requirements.txt and requirements-test.txt are what pip expects; every version once."""
    pins: dict[str, str] = {}
    for name in ('requirements.txt', 'requirements-test.txt'):
        for n, raw in enumerate((ROOT / name).read_text().splitlines(), 1):
            line = raw.split('#', 1)[0].strip()
            if not line or line == '-r requirements.txt':
                continue
            assert '==' in line and not line.startswith(('-', '[')), f'{name}:{n}: {raw!r}'
            dist = line.split('==')[0].split('[')[0].lower()
            assert dist not in pins, f'{dist} pinned twice ({pins.get(dist)} and {name})'
            pins[dist] = name
    assert {'numpy', 'scipy', 'ros-jazzy-rclpy', 'pytest'} <= set(pins)
    # pip parses and resolves both files (everything is installed here: nothing is fetched)
    for name in ('requirements.txt', 'requirements-test.txt'):
        run = subprocess.run([sys.executable, '-m', 'pip', 'install', '--dry-run', '--no-deps',
                              '--quiet', '-r', str(ROOT / name)], capture_output=True, text=True,
                             cwd=ROOT, timeout=120)
        assert run.returncode == 0, run.stderr


def test_setup_reads_the_same_pins():
    """setup.py's install_requires / extras come from the requirements files, nothing else."""
    run = subprocess.run([sys.executable, '-c',
                          'import runpy, setuptools; seen = {}; '
                          'setuptools.setup = lambda **kw: seen.update(kw); '
                          'runpy.run_path("setup.py"); '
                          'print(repr((seen["install_requires"], seen["extras_require"])))'],
                         capture_output=True, text=True, cwd=ROOT, timeout=60,
                         env={k: v for k, v in os.environ.items() if not k.startswith('AMENT')})
    assert run.returncode == 0, run.stderr
    runtime, extras = eval(run.stdout)  # noqa: S307 - our own repr

    def pins(name: str) -> list[str]:
        lines = (r.split('#', 1)[0].strip() for r in (ROOT / name).read_text().splitlines())
        return [r for r in lines if r and not r.startswith('-')]

    assert runtime == pins('requirements.txt') and any(r.startswith('numpy==') for r in runtime)
    assert extras == {'test': pins('requirements-test.txt')}
    assert any(r.startswith('pytest==') for r in extras['test'])
