"""Standstill detection: from the IMU, robust to vibration, with a GNSS witness.

The IMU test is robust to engine vibration; the witness is the GNSS speed.

Method
------
Time is cut into blocks of ``block`` seconds on a grid from the first sample (block ``k``
holds the samples with ``floor((t - t_first) / block) == k``); each block is reduced to its
mean rate and mean specific force. A block mean is a low-pass filter: a boxcar of 0.2 s has
its nulls at multiples of 5 Hz and passes about 3 % of a 29 or 31 Hz line (the idling engine
of a car), and it divides white noise by ``sqrt(0.2 s * rate)``: what remains is motion.
A window is the last ``window / block`` blocks;
it is still when all of them have samples and

* every block-mean rate is within ``gyro_rate_max`` (rad/s) of ``gyro_bias``;
* every block-mean specific force is within ``accel_dev_max`` (m/s^2) of the window's mean
  (low-frequency changes of the specific force vector: accelerating, tilting, swaying);
* optionally, the window-mean specific force's norm is within ``accel_norm_max`` (m/s^2) of
  ``gravity`` (a plausibility check: a sensor bias of 14 mg alone moves it by 0.14 m/s^2);

and, when a GNSS speed witness is given, the latest speed (stamped at or before the sample,
at most ``speed_timeout`` old) is at most ``speed_max``. The witness can only veto.

The online :class:`StandstillDetector` decides at each block boundary over the blocks closed so
far, so the answer for a sample is that of the window ending at the block before it (a delay of
up to one block); per sample it adds seven numbers. :func:`standstill_mask` gives the same
answer for a whole record at once (``causal=True``) or marks the samples inside still windows
(``causal=False``, for offline use such as calibration). Samples whose block lies before one
already seen (stamps going backwards) are ignored by both.
"""
import math
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np

__all__ = ["StandstillConfig", "StandstillDetector", "WindowStatistics", "window_statistics",
           "standstill_mask"]


@dataclass(frozen=True)
class StandstillConfig:
    """Thresholds in physical units (module docstring).

    The defaults keep a consumer-car IMU at rest still and catch a walk (see
    docs/notes/core.md, "ins_gnss_fusion.core.standstill").

    Attributes
    ----------
    window : float
        Decision window, s.
    block : float
        Block (low-pass) length, s; ``window`` holds ``round(window / block)`` blocks.
    gyro_rate_max : float
        Largest block-mean rate, rad/s, after removing ``gyro_bias``.
    accel_dev_max : float
        Largest block-mean specific force deviation from the window mean, m/s^2.
    accel_norm_max : float or None
        Largest ``| |window-mean f| - gravity |``, m/s^2; None disables the check.
    gravity : float
        Gravity magnitude, m/s^2 (local normal gravity when known).
    speed_max : float
        GNSS speed, m/s, above which the witness vetoes a standstill.
    speed_timeout : float
        Age, s, after which a GNSS speed no longer counts.
    """

    window: float = 1.0
    block: float = 0.2
    gyro_rate_max: float = 0.02
    accel_dev_max: float = 0.2
    accel_norm_max: Optional[float] = 0.5
    gravity: float = 9.80665
    speed_max: float = 0.2
    speed_timeout: float = 1.0

    def __post_init__(self):
        if not (self.block > 0.0 and self.window >= self.block):
            raise ValueError(f"need window >= block > 0, got {self.window}, {self.block}")
        for name in ("gyro_rate_max", "accel_dev_max", "speed_max", "speed_timeout"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.accel_norm_max is not None and not self.accel_norm_max > 0.0:
            raise ValueError(f"accel_norm_max must be > 0 or None, got {self.accel_norm_max}")

    @property
    def blocks(self):
        """Blocks in a window."""
        return max(1, int(round(self.window / self.block)))


class StandstillDetector:
    """Online standstill detector, one sample at a time (module docstring).

    Parameters
    ----------
    config : StandstillConfig
    gyro_bias : array_like, shape (3,)
        Rate removed before the rate test, rad/s (may be updated: :attr:`gyro_bias`).
    """

    def __init__(self, config=StandstillConfig(), gyro_bias=(0.0, 0.0, 0.0)):
        self.config = config
        self.gyro_bias = np.asarray(gyro_bias, dtype=float).reshape(3)
        self._blocks = deque(maxlen=config.blocks)
        self._speeds = deque()
        self._speed = None              # (stamp, speed) of the latest speed in effect
        self.reset()

    def reset(self):
        """Forget all samples (after a long gap or a restart)."""
        self._blocks.clear()
        self.decisions = 0
        self.window_force = (0.0, 0.0, 0.0)
        self._origin = None
        self._block_index = None
        self._sums = [0.0] * 6
        self._count = 0
        self._imu_still = False

    def update_speed(self, t, speed):
        """Give the witness a GNSS horizontal speed (m/s) stamped ``t`` (s), in time order."""
        self._speeds.append((float(t), float(speed)))

    def update(self, t, gyro, accel):
        """Take one sample; return whether the vehicle is still at ``t``.

        Parameters
        ----------
        t : float
            Stamp, s.
        gyro : array_like, shape (3,)
            Rate, rad/s.
        accel : array_like, shape (3,)
            Specific force, m/s^2.
        """
        if self._origin is None:
            self._origin, self._block_index = t, 0
        index = math.floor((t - self._origin) / self.config.block)
        if index > self._block_index:
            self._close_block(index - self._block_index - 1)
            self._block_index = index
        if index == self._block_index:
            g0, g1, g2 = gyro
            a0, a1, a2 = accel
            s = self._sums
            s[0] += g0; s[1] += g1; s[2] += g2; s[3] += a0; s[4] += a1; s[5] += a2  # noqa: E702
            self._count += 1
        return self._imu_still and not self._vetoed(t)

    def next_decision(self):
        """The stamp (s) from which a sample decides the next window; None before any."""
        if self._origin is None:
            return None
        return self._origin + (self._block_index + 1) * self.config.block

    def witness_vetoes_until(self, t0):
        """Until when (s) the GNSS speed witness vetoes a standstill from ``t0``; None.

        The speed in effect at ``t0`` (the last given stamped at or before it) vetoes while
        it is fresh and above ``speed_max``, until it times out or the next one given takes
        over. Nothing is taken from the queue.
        """
        cfg = self.config
        speed, queued, i = self._speed, self._speeds, 0
        while i < len(queued) and queued[i][0] <= t0:
            speed, i = queued[i], i + 1
        if speed is None or t0 - speed[0] > cfg.speed_timeout or not speed[1] > cfg.speed_max:
            return None
        until = speed[0] + cfg.speed_timeout
        return min(until, queued[i][0]) if i < len(queued) else until

    @property
    def imu_still(self):
        """The IMU's own verdict at the last block boundary (without the witness)."""
        return self._imu_still

    #: ``decisions`` counts the block boundaries decided since the last reset, and
    #: ``window_force`` holds the mean specific force (3 floats) of the last window
    #: decided still: a caller can test that window against its own attitude once

    def _close_block(self, empty):
        """Push the finished block's means and ``empty`` empty blocks; decide the window."""
        n = self._count
        self._blocks.append([v / n for v in self._sums] if n else None)
        for _ in range(min(empty, self._blocks.maxlen)):
            self._blocks.append(None)
        self._sums = [0.0] * 6
        self._count = 0
        self._imu_still = self._window_still()
        self.decisions += 1

    def _window_still(self):
        blocks = self._blocks
        if len(blocks) < blocks.maxlen or any(b is None for b in blocks):
            return False
        cfg, bias = self.config, self.gyro_bias
        m = len(blocks)
        mean = [sum(b[3 + i] for b in blocks) / m for i in range(3)]
        for b in blocks:
            rate = math.sqrt((b[0] - bias[0]) ** 2 + (b[1] - bias[1]) ** 2 + (b[2] - bias[2]) ** 2)
            dev = math.sqrt((b[3] - mean[0]) ** 2 + (b[4] - mean[1]) ** 2 + (b[5] - mean[2]) ** 2)
            if rate > cfg.gyro_rate_max or dev > cfg.accel_dev_max:
                return False
        self.window_force = tuple(mean)
        if cfg.accel_norm_max is not None:
            norm = math.sqrt(mean[0] ** 2 + mean[1] ** 2 + mean[2] ** 2)
            return abs(norm - cfg.gravity) <= cfg.accel_norm_max
        return True

    def _vetoed(self, t):
        while self._speeds and self._speeds[0][0] <= t:
            self._speed = self._speeds.popleft()
        if self._speed is None or t - self._speed[0] > self.config.speed_timeout:
            return False
        return self._speed[1] > self.config.speed_max


@dataclass(frozen=True)
class WindowStatistics:
    """Per window, ``m`` windows, the window ending at block ``j``.

    All arrays have the shape (m,).

    Attributes
    ----------
    t_end : ndarray
        End of the window's last block, s.
    gyro_rate : ndarray
        Largest block-mean rate minus bias, rad/s.
    accel_dev : ndarray
        Largest block-mean specific force deviation from the window mean, m/s^2.
    accel_norm : ndarray
        ``| |window-mean f| - gravity |``, m/s^2.
    complete : ndarray of bool
        Every block of the window has samples.
    """

    t_end: np.ndarray
    gyro_rate: np.ndarray
    accel_dev: np.ndarray
    accel_norm: np.ndarray
    complete: np.ndarray

    def still(self, config):
        """The IMU's verdict for each window, shape (m,)."""
        ok = self.complete & (self.gyro_rate <= config.gyro_rate_max) \
            & (self.accel_dev <= config.accel_dev_max)
        if config.accel_norm_max is not None:
            ok &= self.accel_norm <= config.accel_norm_max
        return ok


def _blocks_of(t, config):
    """Block index of each sample (running maximum) and whether the sample is used."""
    t = np.asarray(t, dtype=float)
    index = np.floor((t - t[0]) / config.block).astype(np.int64)
    running = np.maximum.accumulate(index)
    return running, index == running


def window_statistics(t, gyro, accel, config=StandstillConfig(), gyro_bias=(0.0, 0.0, 0.0)):
    """The detector's statistics for every window of a record (vectorized).

    Parameters
    ----------
    t : array_like, shape (n,)
        Stamps, s (n >= 1).
    gyro, accel : array_like, shape (n, 3)
        Rate (rad/s) and specific force (m/s^2).
    config : StandstillConfig
    gyro_bias : array_like, shape (3,)
        Rate removed before the rate statistic, rad/s.

    Returns
    -------
    WindowStatistics
        One window per block ``j >= blocks - 1`` (none when the record is shorter).
    """
    t = np.asarray(t, dtype=float)
    values = np.hstack([np.asarray(gyro, dtype=float) - np.asarray(gyro_bias, dtype=float),
                        np.asarray(accel, dtype=float)])
    block, used = _blocks_of(t, config)
    nb = int(block[-1]) + 1
    counts = np.bincount(block[used], minlength=nb)
    means = np.stack([np.bincount(block[used], weights=values[used, c], minlength=nb)
                      for c in range(6)], axis=-1) / np.maximum(counts, 1)[:, None]
    m = config.blocks
    if nb < m:
        empty = np.empty(0)
        return WindowStatistics(empty, empty, empty, empty, np.empty(0, dtype=bool))
    win = np.lib.stride_tricks.sliding_window_view(means, m, axis=0)   # (nb-m+1, 6, m)
    gyro_rate = np.linalg.norm(win[:, 0:3, :], axis=1).max(axis=-1)
    mean_f = win[:, 3:6, :].mean(axis=-1)
    accel_dev = np.linalg.norm(win[:, 3:6, :] - mean_f[:, :, None], axis=1).max(axis=-1)
    accel_norm = np.abs(np.linalg.norm(mean_f, axis=-1) - config.gravity)
    complete = np.lib.stride_tricks.sliding_window_view(counts > 0, m).all(axis=-1)
    t_end = t[0] + (np.arange(m - 1, nb) + 1) * config.block
    return WindowStatistics(t_end, gyro_rate, accel_dev, accel_norm, complete)


def standstill_mask(t, gyro, accel, config=StandstillConfig(), gyro_bias=(0.0, 0.0, 0.0),
                    speed_t=None, speed=None, causal=True):
    """Standstill of each sample of a whole record.

    Parameters
    ----------
    t, gyro, accel, config, gyro_bias
        As :func:`window_statistics`.
    speed_t, speed : array_like, shape (k,), optional
        GNSS speed witness: stamps (s, increasing) and horizontal speeds (m/s).
    causal : bool
        True: what :class:`StandstillDetector` answers sample by sample. False: every sample
        inside a still window is still (no delay; for offline use).

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    t = np.asarray(t, dtype=float)
    stats = window_statistics(t, gyro, accel, config, gyro_bias)
    block, used = _blocks_of(t, config)
    m = config.blocks
    still_end = np.zeros(int(block[-1]) + 1, dtype=bool)      # window ending at block j
    still_end[m - 1:] = stats.still(config)
    if causal:
        mask = np.where(block >= 1, still_end[np.maximum(block - 1, 0)], False)
    else:
        # block b lies in the windows ending at b .. b + m - 1
        ends = np.convolve(still_end.astype(int), np.ones(m, dtype=int))
        mask = ends[m - 1:m - 1 + still_end.size][block] > 0
    if speed_t is not None:
        mask &= ~_speed_veto(t, np.asarray(speed_t, dtype=float),
                             np.asarray(speed, dtype=float), config)
    return mask


def _speed_veto(t, speed_t, speed, config):
    """True where the latest speed stamped at or before ``t`` is recent and too high."""
    k = np.searchsorted(speed_t, t, side="right") - 1
    valid = k >= 0
    kk = np.maximum(k, 0)
    recent = valid & (t - speed_t[kk] <= config.speed_timeout)
    return recent & (speed[kk] > config.speed_max)
