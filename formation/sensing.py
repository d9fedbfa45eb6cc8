"""The relative-position sensor model of the `sensing:` section (pure numpy).

The bridge computes every (agent, neighbour) true relative vector in the agent's
frame; `SensorModel.apply` turns them into what the sensor reports, in this order:

1. a constant offset per link (`bias.offset` plus a per-link draw of `bias.offset_sigma`);
2. Gaussian noise per axis with std dev `noise.sigma + noise.rel * range`;
3. with probability `outliers.p`, the measurement is replaced by the true vector
   moved by `outliers.size` in a uniformly random direction (not flagged);
4. rounding to `quantization`;
5. a neighbour farther than `range` (true distance) is not measured at all.

The frame-rotation bias is not applied here: it rotates the agent's whole frame
(`frame_errors`), its measurements and its commands alike.

Randomness: the constant biases come from one stream of (seed, "bias"); the draws
of control tick `k` from a stream of (seed, k) alone, so they are the same whichever
agents are measured at that tick and in whichever time mode.
"""

from __future__ import annotations

import math

import numpy as np

SENSING_STREAM = 0x5E4513  # keeps the sensor's random streams apart from others drawn from the seed
BIAS_STREAM = 0xB1A5


def _rng(*words: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([w & 0xFFFFFFFF for w in words]))


def frame_errors(config, n: int, seed: int) -> np.ndarray:
    """Each agent's constant frame-rotation error (rad)."""
    bias = config.bias
    rng = _rng(seed, SENSING_STREAM, BIAS_STREAM, 1)
    draws = rng.standard_normal(n)
    return math.radians(bias.frame_deg) + math.radians(bias.frame_sigma_deg) * draws


def sample_ticks(sensor_hz: float | None, rate_hz: float):
    """A predicate: does control tick `k` take a new measurement?"""
    if sensor_hz is None or sensor_hz >= rate_hz:
        return lambda tick: True
    ratio = sensor_hz / rate_hz

    def is_sample(tick: int) -> bool:
        return tick == 0 or math.floor(tick * ratio + 1e-9) > math.floor((tick - 1) * ratio + 1e-9)

    return is_sample


class SensorModel:
    """The sensor of every link at once; links are the rows of the arrays passed in."""

    def __init__(self, config, links: int, seed: int):
        self.config = config
        self.links = links
        self.seed = seed
        bias = config.bias
        rng = _rng(seed, SENSING_STREAM, BIAS_STREAM, 0)
        self.offsets = np.asarray(
            bias.offset, dtype=float
        ) + bias.offset_sigma * rng.standard_normal((links, 2))
        self.range = math.inf if config.range is None else float(config.range)
        self.outliers = 0  # outliers applied so far

    def apply(self, tick: int, true_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True vectors (links, 2) in the agents' frames -> (measured (links, 2), visible)."""
        config = self.config
        distance = np.hypot(true_rel[:, 0], true_rel[:, 1])
        rng = _rng(self.seed, SENSING_STREAM, tick)
        gauss = rng.standard_normal((self.links, 2))
        draw_outlier = rng.random(self.links)
        direction = rng.uniform(0.0, 2.0 * np.pi, self.links)
        measured = true_rel + self.offsets
        std = config.noise.sigma + config.noise.rel * distance
        measured = measured + std[:, None] * gauss
        outlier = draw_outlier < config.outliers.p
        if outlier.any():
            jump = config.outliers.size * np.stack([np.cos(direction), np.sin(direction)], -1)
            measured[outlier] = true_rel[outlier] + jump[outlier]
            self.outliers += int(outlier.sum())
        if config.quantization > 0.0:
            measured = config.quantization * np.round(measured / config.quantization)
        return measured, distance <= self.range
