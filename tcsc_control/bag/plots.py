"""Figures of recorded runs (several runs overlaid), one function per figure kind, saved as PNG.

Style after the dissertation's figures: one panel per machine or TCSC stacked over a shared time
axis in seconds, runs told apart by line style, axes labelled with units.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tcsc_control.bag.reader import RunData, TopicSeries  # noqa: E402

_STYLES = [dict(color='k', linestyle='-'), dict(color='0.35', linestyle='--'),
           dict(color='k', linestyle='-.'), dict(color='0.5', linestyle=':'),
           dict(color='tab:blue', linestyle='-'), dict(color='tab:red', linestyle='--')]


def run_label(run: RunData) -> str:
    return Path(run.path.rstrip('/')).name or run.path


def _sorted(s: TopicSeries) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(s.t_s, kind='stable')
    return s.t_s[order], s.values[order]


def _panels(runs: Sequence[RunData], topic: str, columns: Sequence[int] | None,
            ylabel_of, scale: float, title: str, path: Path) -> Path | None:
    series = [(r, r.series.get(topic)) for r in runs]
    series = [(r, s) for r, s in series if s is not None and s.count]
    if not series:
        return None
    labels = series[0][1].labels
    cols = list(range(len(labels))) if columns is None else list(columns)
    fig, axes = plt.subplots(len(cols), 1, sharex=True, squeeze=False,
                             figsize=(7.0, 1.6 + 1.7 * len(cols)))
    for ax, c in zip(axes[:, 0], cols):
        for j, (run, s) in enumerate(series):
            if c >= s.values.shape[1]:
                continue
            t, v = _sorted(s)
            ax.plot(t, v[:, c] * scale, label=run_label(run), linewidth=1.1,
                    **_STYLES[j % len(_STYLES)])
        ax.set_ylabel(ylabel_of(labels[c]))
        ax.grid(True, linewidth=0.3)
    axes[-1, 0].set_xlabel('time (s)')
    axes[0, 0].set_title(title)
    if len(series) > 1:
        axes[0, 0].legend(fontsize='small', loc='best')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _machine(label: str) -> str:
    return label.split('_')[1]


def plot_rel_angles(runs: Sequence[RunData], out_dir: Path) -> Path | None:
    return _panels(runs, 'grid/rotor_angles', None,
                   lambda lb: f'δ{_machine(lb)} − δ1 (deg)', 180.0 / np.pi,
                   'Relative rotor angles', out_dir / 'rel_angles.png')


def plot_speeds(runs: Sequence[RunData], out_dir: Path) -> Path | None:
    return _panels(runs, 'grid/rotor_speeds', None, lambda lb: f'ω{_machine(lb)} (p.u.)', 1.0,
                   'Rotor speeds', out_dir / 'speeds.png')


def plot_susceptance(runs: Sequence[RunData], out_dir: Path) -> Path | None:
    return _panels(runs, 'tcsc/susceptance_cmd', None, lambda lb: f'u{_machine(lb)} (p.u.)', 1.0,
                   'TCSC susceptance command', out_dir / 'susceptance_cmd.png')


def plot_tcsc_phasors(runs: Sequence[RunData], out_dir: Path) -> Path | None:
    """Bus voltage magnitudes (p.u.) and angles (deg) at both ends of each TCSC."""
    series = [(r, r.series.get('grid/tcsc_phasors')) for r in runs]
    series = [(r, s) for r, s in series if s is not None and s.count]
    if not series:
        return None
    n_tcsc = len(series[0][1].item_ids)
    fig, axes = plt.subplots(2, n_tcsc, sharex=True, squeeze=False,
                             figsize=(7.0 * max(1, n_tcsc) ** 0.5, 5.0))
    for k, item in enumerate(series[0][1].item_ids):
        for j, (run, s) in enumerate(series):
            if k >= len(s.item_ids):
                continue
            t, v = _sorted(s)
            style = _STYLES[j % len(_STYLES)]
            base = 4 * k
            for end, offset, width in (('from', 0, 1.2), ('to', 2, 0.7)):
                lab = f'{run_label(run)} {end}' if len(series) > 1 else f'{end} bus'
                axes[0, k].plot(t, v[:, base + offset], label=lab, linewidth=width, **style)
                axes[1, k].plot(t, np.degrees(v[:, base + offset + 1]), label=lab,
                                linewidth=width, **style)
        axes[0, k].set_title(f'TCSC {item} bus phasors')
        axes[0, k].set_ylabel('V (p.u.)')
        axes[1, k].set_ylabel('θ − δ1 (deg)')
        axes[1, k].set_xlabel('time (s)')
        for ax in axes[:, k]:
            ax.grid(True, linewidth=0.3)
        axes[0, k].legend(fontsize='x-small', loc='best')
    fig.tight_layout()
    path = out_dir / 'tcsc_phasors.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_runs(runs: Sequence[RunData], out_dir: str | os.PathLike) -> list[Path]:
    """Write every figure kind for ``runs`` (overlaid) into ``out_dir``; returns the files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [f(runs, out) for f in (plot_rel_angles, plot_speeds, plot_susceptance,
                                    plot_tcsc_phasors)]
    return [f for f in files if f is not None]
