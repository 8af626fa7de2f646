"""Communication impairment model of one wide-area link (pure, seeded, no ROS).

A message submitted at time ``t`` (seconds on the link's clock) is

1. lost with a Bernoulli probability ``loss`` or by the Gilbert–Elliott two-state burst model
   (state good/bad; per message the state first moves good→bad with ``ge_p_good_to_bad`` or
   bad→good with ``ge_p_bad_to_good``, then the message is lost with ``ge_loss_good`` /
   ``ge_loss_bad``); a message is dropped when either model drops it;
2. otherwise due at ``t + D + J (+ R)``: the constant delay ``D = delay_samples·h + delay_ms/1000``,
   a jitter ``J`` uniform on ``[0, jitter_samples·h + jitter_ms/1000]`` and, with probability
   ``reorder``, an extra hold-back ``R = reorder_delay_samples·h`` that makes it arrive after its
   successors;
3. with probability ``duplicate`` delivered twice (the copy gets its own jitter draw);
4. its values (never the t_s/sample header, which is not part of ``values``) get additive Gaussian
   noise of standard deviation ``noise_std`` (a scalar or one value per element).

The clock is whatever the caller passes: in lockstep the simulation time of the plant's current
sample (delays are then whole samples, fully deterministic: a message is delivered at the first
sample whose time is >= its due time), in real time ``time.monotonic()``.
Every message draws the same fixed set of uniforms in the same order, so the same seed and
configuration give the same delivered/dropped sequence.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import asdict, dataclass, fields
from typing import Any, NamedTuple, Sequence

import numpy as np

# Tolerance of the "is it due" comparison: sample times are k·h computed in floating point.
DUE_EPS_S = 1e-9


class ImpairmentConfigError(ValueError):
    """An impairment parameter is out of range (the message names the allowed range)."""


@dataclass(frozen=True)
class ImpairmentConfig:
    """Parameters of one link direction. Probabilities in [0, 1], delays >= 0."""

    delay_samples: int = 0
    delay_ms: float = 0.0
    jitter_samples: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    ge_p_good_to_bad: float = 0.0
    ge_p_bad_to_good: float = 1.0
    ge_loss_good: float = 0.0
    ge_loss_bad: float = 1.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay_samples: float = 1.0
    noise_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ('loss', 'ge_p_good_to_bad', 'ge_p_bad_to_good', 'ge_loss_good', 'ge_loss_bad',
                     'duplicate', 'reorder'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ImpairmentConfigError(f'{name} is a probability in [0, 1], got {v!r}')
        for name in ('delay_ms', 'jitter_samples', 'jitter_ms', 'reorder_delay_samples', 'noise_std'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ImpairmentConfigError(f'{name} must be a finite number >= 0, got {v!r}')
        if not (isinstance(self.delay_samples, (int, np.integer)) and self.delay_samples >= 0):
            raise ImpairmentConfigError(f'delay_samples must be an integer >= 0, got {self.delay_samples!r}')
        if self.ge_p_good_to_bad > 0 and self.ge_p_bad_to_good <= 0:
            raise ImpairmentConfigError('ge_p_bad_to_good must be > 0 when ge_p_good_to_bad > 0 '
                                        '(else the link stays in the bad state for ever)')

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> 'ImpairmentConfig':
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ImpairmentConfigError(f'unknown impairment parameter(s) {unknown}; allowed: {sorted(known)}')
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def uses_gilbert_elliott(self) -> bool:
        return self.ge_p_good_to_bad > 0.0

    def constant_delay_s(self, h_s: float) -> float:
        return self.delay_samples * h_s + self.delay_ms * 1e-3

    def max_jitter_s(self, h_s: float) -> float:
        return self.jitter_samples * h_s + self.jitter_ms * 1e-3

    def ge_bad_fraction(self) -> float:
        """Stationary probability of the bad state, p_gb / (p_gb + p_bg)."""
        if not self.uses_gilbert_elliott:
            return 0.0
        return self.ge_p_good_to_bad / (self.ge_p_good_to_bad + self.ge_p_bad_to_good)

    def expected_loss_fraction(self) -> float:
        """Long-run fraction of submitted messages that are dropped."""
        pb = self.ge_bad_fraction()
        ge = (1 - pb) * self.ge_loss_good + pb * self.ge_loss_bad if self.uses_gilbert_elliott else 0.0
        return 1.0 - (1.0 - self.loss) * (1.0 - ge)

    def is_identity(self) -> bool:
        return self == ImpairmentConfig(reorder_delay_samples=self.reorder_delay_samples)


class Delivery(NamedTuple):
    """A message leaving the link: its submission order, payload, (noisy) values and times."""

    seq: int
    payload: Any
    values: np.ndarray | None
    submitted_s: float
    due_s: float
    duplicate: bool


class _Running:
    """Count, mean, variance (Welford), min and max without keeping the samples."""

    __slots__ = ('n', 'mean', 'm2', 'min', 'max')

    def __init__(self) -> None:
        self.n, self.mean, self.m2, self.min, self.max = 0, 0.0, 0.0, math.inf, -math.inf

    def add(self, x: float) -> None:
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self.m2 += d * (x - self.mean)
        self.min = min(self.min, x)
        self.max = max(self.max, x)

    def summary(self, scale: float = 1.0) -> dict[str, float]:
        if not self.n:
            return {'n': 0, 'mean': 0.0, 'std': 0.0, 'min': 0.0, 'max': 0.0}
        std = math.sqrt(self.m2 / (self.n - 1)) if self.n > 1 else 0.0
        return {'n': self.n, 'mean': self.mean * scale, 'std': std * scale,
                'min': self.min * scale, 'max': self.max * scale}


class ImpairedChannel:
    """One direction of one link: ``submit`` messages, ``poll`` the ones that are due.

    ``h_s`` converts the per-sample parameters to seconds. ``record_trace`` keeps, per submitted
    message, ``(seq, dropped, copies)`` — for reproducibility checks; off by default so that a long
    soak does not grow memory.
    """

    def __init__(self, config: ImpairmentConfig, h_s: float, seed: int = 0, name: str = '',
                 record_trace: bool = False) -> None:
        if not (math.isfinite(h_s) and h_s > 0):
            raise ImpairmentConfigError(f'h_s must be a positive sample time (s), got {h_s!r}')
        self.config = config
        self.h_s = float(h_s)
        self.name = name
        self.seed = int(seed)
        self.record_trace = record_trace
        self._d_s = config.constant_delay_s(self.h_s)
        self._j_s = config.max_jitter_s(self.h_s)
        self._r_s = config.reorder_delay_samples * self.h_s
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._queue: list[tuple[float, int, int, Delivery]] = []
        self._seq = 0
        self._tiebreak = 0
        self._ge_bad = False
        self._max_delivered_seq = -1
        self.submitted = 0
        self.dropped = 0
        self.dropped_bernoulli = 0
        self.dropped_burst = 0
        self.delivered = 0
        self.duplicated = 0
        self.reordered = 0
        self.held_back = 0
        self._burst = 0
        self._bursts = _Running()
        self._latency = _Running()
        self.trace: list[tuple[int, bool, int]] = []

    # -- input -------------------------------------------------------------------------------
    def submit(self, payload: Any, t_s: float, values: Sequence[float] | np.ndarray | None = None,
               noise_std: float | np.ndarray | None = None) -> bool:
        """Offer a message at time ``t_s``; False if the link dropped it (it is then counted).

        ``noise_std`` (scalar or one per element of ``values``) overrides ``config.noise_std``.
        """
        cfg = self.config
        # Fixed draw order per message: GE transition, GE loss, Bernoulli loss, jitter, reorder,
        # duplicate, duplicate jitter. Noise draws follow (only when the message survives).
        u = self._rng.random(7)
        seq = self._seq
        self._seq += 1
        self.submitted += 1
        lost_burst = False
        if cfg.uses_gilbert_elliott:
            if self._ge_bad:
                self._ge_bad = not (u[0] < cfg.ge_p_bad_to_good)
            else:
                self._ge_bad = u[0] < cfg.ge_p_good_to_bad
            lost_burst = u[1] < (cfg.ge_loss_bad if self._ge_bad else cfg.ge_loss_good)
        lost_bern = u[2] < cfg.loss
        if lost_burst or lost_bern:
            self.dropped += 1
            self.dropped_burst += int(lost_burst)
            self.dropped_bernoulli += int(lost_bern and not lost_burst)
            self._burst += 1
            if self.record_trace:
                self.trace.append((seq, True, 0))
            return False
        if self._burst:
            self._bursts.add(self._burst)
            self._burst = 0
        vals = None
        if values is not None:
            vals = np.array(values, dtype=float)
            std = cfg.noise_std if noise_std is None else noise_std
            if np.any(np.asarray(std) > 0.0):
                vals = vals + self._rng.standard_normal(vals.shape) * std
        due = t_s + self._d_s + u[3] * self._j_s
        if u[4] < cfg.reorder:
            due += self._r_s
            self.held_back += 1
        self._push(Delivery(seq, payload, vals, t_s, due, False))
        copies = 1
        if u[5] < cfg.duplicate:
            self.duplicated += 1
            copies = 2
            self._push(Delivery(seq, payload, vals, t_s, t_s + self._d_s + u[6] * self._j_s, True))
        if self.record_trace:
            self.trace.append((seq, False, copies))
        return True

    def _push(self, d: Delivery) -> None:
        self._tiebreak += 1
        heapq.heappush(self._queue, (d.due_s, d.seq, self._tiebreak, d))

    # -- output ------------------------------------------------------------------------------
    def poll(self, t_s: float) -> list[Delivery]:
        """Every message due at or before ``t_s``, in due order (ties: submission order)."""
        out: list[Delivery] = []
        q = self._queue
        while q and q[0][0] <= t_s + DUE_EPS_S:
            d = heapq.heappop(q)[3]
            out.append(d)
            self.delivered += 1
            self._latency.add(t_s - d.submitted_s)
            if d.seq < self._max_delivered_seq and not d.duplicate:
                self.reordered += 1
            self._max_delivered_seq = max(self._max_delivered_seq, d.seq)
        return out

    @property
    def pending(self) -> int:
        return len(self._queue)

    def next_due_s(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    # -- statistics --------------------------------------------------------------------------
    def loss_fraction(self) -> float:
        return self.dropped / self.submitted if self.submitted else 0.0

    def stats(self) -> dict[str, Any]:
        """Counts, measured loss fraction, latency (ms and samples) and loss-burst lengths."""
        lat_ms = self._latency.summary(1e3)
        lat_samples = self._latency.summary(1.0 / self.h_s)
        bursts = self._bursts.summary()
        return {
            'submitted': self.submitted, 'dropped': self.dropped, 'dropped_bernoulli': self.dropped_bernoulli,
            'dropped_burst': self.dropped_burst, 'delivered': self.delivered, 'duplicated': self.duplicated,
            'reordered': self.reordered, 'held_back': self.held_back, 'pending': self.pending,
            'loss_fraction': self.loss_fraction(),
            'expected_loss_fraction': self.config.expected_loss_fraction(),
            'latency_ms_mean': lat_ms['mean'], 'latency_ms_std': lat_ms['std'],
            'latency_ms_min': lat_ms['min'], 'latency_ms_max': lat_ms['max'],
            'latency_samples_mean': lat_samples['mean'], 'latency_samples_max': lat_samples['max'],
            'loss_bursts': bursts['n'], 'loss_burst_mean': bursts['mean'], 'loss_burst_max': bursts['max'],
        }
