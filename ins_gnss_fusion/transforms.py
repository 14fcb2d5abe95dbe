"""Rigid transforms between ROS frames (REP-105 map, odom, base_link).

A transform ``T_ab`` (parent ``a``, child ``b``) is what a ``TransformStamped`` from ``a`` to
``b`` or the pose of an ``Odometry`` (``header.frame_id`` a, ``child_frame_id`` b) holds: the
position ``pos`` of b's origin on a's axes (m) and the Hamilton quaternion ``quat`` of b's
orientation in a, in ROS's order ``(x, y, z, w)``, so that ``v_a = R(quat) v_b + pos``.
Composition follows the frames: ``compose(T_ab, T_bc) = T_ac``, and REP-105's
``map -> odom`` is ``compose(T_map_base, invert(T_odom_base))`` (:func:`map_to_odom`).

Every function takes one transform (``pos`` (3,), ``quat`` (4,)) or n of them (``(n, 3)``,
``(n, 4)``) alike. :class:`PoseBuffer` keeps the recent stamped ``odom -> base_link`` poses
of a local odometry and gives the pose at a stamp: position interpolated linearly,
orientation by slerp, the latest pose held for a stamp after it (as robot_localization,
which takes the latest ``odom -> base_link`` from TF for its ``map -> odom``).
"""
from __future__ import annotations

import bisect
import math
from typing import NamedTuple

import numpy as np

__all__ = ["Transform", "quat_mult", "quat_conj", "quat_rotate", "compose", "invert", "slerp",
           "interpolate", "map_to_odom", "rotation_angle", "PoseBuffer"]


class Transform(NamedTuple):
    """``T_ab``: position of b in a (m) and Hamilton quaternion ``(x, y, z, w)``."""

    pos: np.ndarray
    quat: np.ndarray


def _transform(t):
    return Transform(np.asarray(t[0], dtype=float), np.asarray(t[1], dtype=float))


def quat_mult(a, b):
    """The Hamilton product ``a (x) b`` of (x, y, z, w) quaternions.

    ``R(ab) = R(a) R(b)``.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    vec = aw * bv + bw * av + np.cross(av, bv)
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    return np.concatenate([vec, w], axis=-1)


def quat_conj(q):
    """Conjugate ``(-x, -y, -z, w)``: the inverse rotation of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_rotate(q, v):
    """``R(q) v`` for unit quaternions ``q`` (..., 4) and vectors ``v`` (..., 3)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    qv, qw = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(qv, v)
    return v + qw * t + np.cross(qv, t)


def _normalized(q):
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def compose(t_ab, t_bc):
    """``T_ac`` from ``T_ab`` and ``T_bc``.

    ``pos_ab + R_ab pos_bc``, ``q_ab (x) q_bc``.
    """
    t_ab, t_bc = _transform(t_ab), _transform(t_bc)
    return Transform(t_ab.pos + quat_rotate(t_ab.quat, t_bc.pos),
                     _normalized(quat_mult(t_ab.quat, t_bc.quat)))


def invert(t_ab):
    """``T_ba`` of ``T_ab``: ``-R_ab^T pos_ab``, ``conj(q_ab)``."""
    t_ab = _transform(t_ab)
    q_ba = quat_conj(t_ab.quat)
    return Transform(-quat_rotate(q_ba, t_ab.pos), q_ba)


def map_to_odom(map_base, odom_base):
    """REP-105's ``T_map_odom``: ``T_map_base (x) T_odom_base^-1``.

    Then ``compose(T_map_odom, T_odom_base) = T_map_base``: the fused pose, on a TF tree where
    the local odometry keeps ``odom -> base_link``.
    """
    return compose(map_base, invert(odom_base))


def slerp(q0, q1, s):
    """Spherical linear interpolation from ``q0`` (s = 0) to ``q1`` (s = 1).

    The shortest path. ``s`` a scalar or (n,) array; quaternions (4,) or (n, 4). Nearly
    equal rotations (the angle below 1e-6 rad) are interpolated linearly and normalized,
    where slerp's weights would divide by a vanishing sine.
    """
    q0 = _normalized(np.asarray(q0, dtype=float))
    q1 = _normalized(np.asarray(q1, dtype=float))
    s = np.asarray(s, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)           # q and -q are one rotation: the short way
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    small = theta < 1e-6
    sin_theta = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / sin_theta)
    w1 = np.where(small, s, np.sin(s * theta) / sin_theta)
    return _normalized(w0 * q0 + w1 * q1)


def interpolate(t0, t1, s):
    """The transform a fraction ``s`` of the way from ``t0`` to ``t1``.

    Position linearly, orientation by :func:`slerp`.
    """
    t0, t1 = _transform(t0), _transform(t1)
    s_arr = np.asarray(s, dtype=float)
    return Transform(t0.pos + s_arr[..., None] * (t1.pos - t0.pos), slerp(t0.quat, t1.quat, s))


def rotation_angle(q0, q1):
    """The angle (rad, in [0, pi]) of the rotation between ``q0`` and ``q1``."""
    rel = quat_mult(quat_conj(q0), q1)
    vec = np.linalg.norm(rel[..., :3], axis=-1)
    return 2.0 * np.arctan2(vec, np.abs(rel[..., 3]))


class PoseBuffer:
    """The last ``span`` s of stamped poses of one frame, by stamp.

    :meth:`push` refuses a stamp that is not after the newest one (the reason, else '');
    ``restart_after`` such refusals in a row (a source restarted, a bag looped) empty the
    buffer and take the pose, counted in ``restarts``. :meth:`at` gives the pose at a stamp.
    """

    def __init__(self, span=5.0, restart_after=5):
        self.span = float(span)
        self.restart_after = int(restart_after)
        self.restarts = 0
        self._t = []
        self._poses = []
        self._refused_in_a_row = 0

    def __len__(self):
        return len(self._t)

    @property
    def newest(self):
        """The newest stamp (s), or None when empty."""
        return self._t[-1] if self._t else None

    def push(self, t, pose):
        """Add ``pose`` (a :class:`Transform`) at stamp ``t`` (s); '' or why it is refused."""
        if self._t and t <= self._t[-1]:
            self._refused_in_a_row += 1
            if self._refused_in_a_row < self.restart_after:
                return "duplicate stamp" if t == self._t[-1] else "stamp went backwards"
            self.restarts += 1
            self._t, self._poses = [], []
        self._refused_in_a_row = 0
        self._t.append(float(t))
        self._poses.append(_transform(pose))
        cut = bisect.bisect_left(self._t, self._t[-1] - self.span)
        cut = min(cut, len(self._t) - 2) if len(self._t) > 1 else 0
        if cut > 0:
            del self._t[:cut], self._poses[:cut]
        return ""

    def at(self, t, max_hold):
        """``(pose, how)``: the pose at stamp ``t``, and how it was obtained.

        ``how`` is 'interpolated' (between the two poses around ``t``, or the pose at ``t``
        itself) or 'held' (``t`` after the newest pose by at most ``max_hold`` s: the newest
        pose); else ``pose`` is None and ``how`` says why.
        """
        if not self._t:
            return None, "no pose yet"
        newest = self._t[-1]
        if t > newest:
            if t - newest <= max_hold:
                return self._poses[-1], "held"
            return None, (f"the latest pose is {t - newest:.3f} s older than the solution "
                          f"(more than {max_hold:g} s)")
        i = bisect.bisect_left(self._t, t)
        if self._t[i] == t:
            return self._poses[i], "interpolated"
        if i == 0:
            return None, (f"the solution is {self._t[0] - t:.3f} s older than the oldest "
                          f"pose kept")
        t0, t1 = self._t[i - 1], self._t[i]
        s = (t - t0) / (t1 - t0)
        if not math.isfinite(s):
            return None, "stamps too close to interpolate"
        return interpolate(self._poses[i - 1], self._poses[i], s), "interpolated"
