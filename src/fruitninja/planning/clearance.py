"""Keeping the blade clear of what it must not touch: the predicted paths of fruit it is not cutting, every
bomb, the fruit it is cutting before the moment of the cut, and, at rest, everything still in flight.

Only the blade has collision geometry (see ``fruitninja.world``), so clearance is the distance between the
blade's box in K and each object's sphere on its predicted path, sampled along the motion. The margin grows
with the prediction's uncertainty (2σ of the predicted centre, capped); the fruit being cut, where the blade
passes it soon, with its whole 2σ. World frame W, metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fruitninja.planning.motion import Segment, evaluate_quintic
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import FruitPrediction

FRUIT_CLEARANCE_M = 0.03
"""The blade passes at least this far (m) from a fruit it is not cutting (on top of the uncertainty)."""

BOMB_CLEARANCE_M = 0.06
"""… and at least this far (m) from a bomb."""

PIECES_CLEARANCE_M = 0.05
PIECES_SPREAD_MPS = 0.4
PIECES_SPREAD_CAP_M = 0.35
"""A resting blade keeps PIECES_CLEARANCE_M (m) from the path of a sliced fruit's pieces, plus how far they
have spread from it since (PIECES_SPREAD_MPS per second: half the pieces' separation speed and their spin,
at most PIECES_SPREAD_CAP_M)."""

TARGET_CLEARANCE_M = 0.015
TARGET_CLEARANCE_CUTOFF_S = 0.03
"""Before the last TARGET_CLEARANCE_CUTOFF_S (s) of a swing into a fruit, the blade keeps this far (m) from
it: a wind-up that swept through the fruit would knock it, and the arm, about."""

TARGET_UNCERTAINTY_HORIZON_S = 0.3
"""… and, where it passes that fruit within this long (s) after the track's last frame, 2σ of the fruit's
centre more, uncapped: a fruit launched fast rises through the arm's way to a cut on its way down a few
tenths of a second after it is first seen, and by the time later frames sharpen its track the arm could no
longer get out of the way."""

UNCERTAINTY_CAP_M = 0.06
"""The uncertainty added to a margin is 2σ of the predicted centre, at most this (m): a fresh, vague track
would otherwise block the whole workspace."""

SAMPLE_SPACING_S = 0.01
"""Motions are checked every this many seconds (the blade moves at most a few cm in that time)."""

REST_HORIZON_S = 2.5
"""A resting blade must stay clear of every object's path for this long (s) after it comes to rest."""

REST_SAMPLE_SPACING_S = 0.02
"""Time between checks (s) of a resting blade against the paths (fruit fall at most ~20 cm in that time)."""


@dataclass(frozen=True, order=True)
class Harm:
    """How badly a motion that is not clear comes to the objects in view, compared field by field (less is
    less harm): the bombs the blade is predicted to touch, the bombs it comes within their margin of, how
    deep it comes into a bomb's margin (m, to the centimetre), the fruit the blade is predicted to meet, the
    objects it comes within their margin of. Touching a bomb ends the round; passing near one may still miss
    it, so the shallower the better. A fruit met on its predicted path is bumped, and one that meets a blade
    at rest or braking knocks the arm past its speed limits; one passing within its margin may well miss it."""

    bombs_touched: int
    bombs_too_close: int
    bomb_intrusion_m: float
    fruits_struck: int
    objects_too_close: int

    @property
    def clear(self) -> bool:
        """True when the motion keeps its margin from every object."""
        return self.objects_too_close == 0

    @property
    def strikes(self) -> bool:
        """True when the blade is predicted to meet a fruit or to come within a bomb's margin (which it must
        never touch), not just to pass within a fruit's margin."""
        return self.fruits_struck > 0 or self.bombs_too_close > 0


CLEAR = Harm(0, 0, 0.0, 0, 0)
"""The harm of a motion clear of everything."""


@dataclass(frozen=True)
class BladeSweep:
    """The blade's poses along a motion: sim times (s), rotations R_WK (n, 3, 3) and origins p_WK (n, 3);
    for a planned motion also the arm's joint positions ``q`` (rad) and velocities ``v`` (rad/s), (n, joints)
    (None when only poses are known)."""

    times: np.ndarray
    R_WK: np.ndarray
    p_WK: np.ndarray
    q: np.ndarray | None = None
    v: np.ndarray | None = None

    @staticmethod
    def along(ninja: NinjaModel, start_s: float, segments: list[Segment],
              spacing_s: float = SAMPLE_SPACING_S) -> BladeSweep:
        """The blade along ``segments`` played one after another from sim time ``start_s`` (s)."""
        n = ninja.num_joints
        times, rotations, origins = [np.zeros(0)], [np.zeros((0, 3, 3))], [np.zeros((0, 3))]
        positions, velocities = [np.zeros((0, n))], [np.zeros((0, n))]
        offset = start_s
        for segment in segments:
            count = max(2, int(np.ceil(segment.duration / spacing_s)) + 1)
            local = np.linspace(0.0, segment.duration, count)
            times.append(offset + local)
            if not np.any(segment.coefficients[1:]):
                q = np.repeat(segment.start.q[None, :], count, axis=0)
                v = np.zeros_like(q)
                R, p = ninja.katana_poses(segment.start.q[None, :])
                R, p = np.repeat(R, count, axis=0), np.repeat(p, count, axis=0)
            else:
                q, v, _ = evaluate_quintic(segment.coefficients, local)
                R, p = ninja.katana_poses(q)
            rotations.append(R)
            origins.append(p)
            positions.append(q)
            velocities.append(v)
            offset += segment.duration
        return BladeSweep(np.concatenate(times), np.concatenate(rotations), np.concatenate(origins),
                          np.concatenate(positions), np.concatenate(velocities))

    @staticmethod
    def resting(ninja: NinjaModel, q: np.ndarray, start_s: float, duration_s: float = REST_HORIZON_S) -> BladeSweep:
        """The blade held at ``q`` from ``start_s`` for ``duration_s`` (s)."""
        times = np.arange(start_s, start_s + duration_s + 1e-9, REST_SAMPLE_SPACING_S)
        R, p = ninja.katana_poses(np.asarray(q, dtype=float)[None, :])
        return BladeSweep(times, np.broadcast_to(R[0], (len(times), 3, 3)), np.broadcast_to(p[0], (len(times), 3)))

    def first_touch(self, gaps: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | None:
        """When the blade first touches an object whose surface is ``gaps`` (m, per sample; see
        ``Clearance.gaps``) away, and the arm's q (rad) and q̇ (rad/s) then, interpolated between the samples
        around the touch; None when it never touches, touches from the start, or joint states are unknown."""
        touching = np.flatnonzero(gaps <= 0.0)
        if self.q is None or len(touching) == 0 or touching[0] == 0:
            return None
        i = int(touching[0])
        share = float(gaps[i - 1] / (gaps[i - 1] - gaps[i]))
        time_s = float(self.times[i - 1] + share * (self.times[i] - self.times[i - 1]))
        q = self.q[i - 1] + share * (self.q[i] - self.q[i - 1])
        v = self.v[i - 1] + share * (self.v[i] - self.v[i - 1])
        return time_s, q, v


class Clearance:
    """Distances between the blade and predicted objects, and which objects a motion comes too close to."""

    def __init__(self, ninja: NinjaModel):
        blade = ninja.blade
        self._half_size = 0.5 * np.array([blade.width, blade.y_max - blade.y_min, blade.thickness])
        self._centre_K = np.asarray(blade.centre_K, dtype=float)

    def gaps(self, sweep: BladeSweep, prediction: FruitPrediction) -> np.ndarray:
        """Distance (m) from the object's surface to the blade box at each sample (negative: overlapping)."""
        p_W = prediction.position_at(sweep.times)
        p_K = np.einsum("nji,nj->ni", sweep.R_WK, p_W - sweep.p_WK) - self._centre_K
        outside = np.maximum(np.abs(p_K) - self._half_size, 0.0)
        return np.linalg.norm(outside, axis=1) - prediction.radius_m

    @staticmethod
    def margins(sweep: BladeSweep, prediction: FruitPrediction) -> np.ndarray:
        """The clearance (m) the blade must keep from ``prediction`` at each sample: the object's kind's
        margin plus 2σ of its predicted centre (capped)."""
        base = BOMB_CLEARANCE_M if prediction.is_bomb else FRUIT_CLEARANCE_M
        if prediction.fallen_pieces:
            spread = PIECES_SPREAD_MPS * np.maximum(sweep.times - prediction.reference_time_s, 0.0)
            base = PIECES_CLEARANCE_M + np.minimum(spread, PIECES_SPREAD_CAP_M)
        return base + np.minimum(Clearance.uncertainty(sweep.times, prediction), UNCERTAINTY_CAP_M)

    @staticmethod
    def uncertainty(times: np.ndarray, prediction: FruitPrediction) -> np.ndarray:
        """2σ (m) of ``prediction``'s centre at sim times ``times`` (s), from its covariance (0 without one)."""
        covariance = prediction.covariance
        if not np.any(covariance):
            return np.zeros(len(times))
        dt = times - prediction.reference_time_s
        variance = (np.trace(covariance[:3, :3]) + 2.0 * dt * np.trace(covariance[:3, 3:])
                    + dt**2 * np.trace(covariance[3:, 3:]))
        return 2.0 * np.sqrt(np.maximum(variance, 0.0))

    def collides(self, sweep: BladeSweep, prediction: FruitPrediction) -> bool:
        """True when the blade comes within its margin of the object anywhere along ``sweep``."""
        return bool(np.any(self.gaps(sweep, prediction) < self.margins(sweep, prediction)))

    def harm(self, sweeps: list[BladeSweep], objects: list[FruitPrediction], too_close: frozenset[int]) -> Harm:
        """The ``Harm`` of a motion made of ``sweeps`` whose blade comes within the margin of the objects
        ``too_close`` (ids among ``objects``), judged on the bombs among them and on the fruit it meets."""
        sampled = [sweep for sweep in sweeps if len(sweep.times)]
        bombs = [o for o in objects if o.is_bomb and o.fruit_id in too_close]
        touched, intrusion = 0, 0.0
        for bomb in bombs:
            gaps = [self.gaps(sweep, bomb) for sweep in sampled]
            touched += any(bool(np.any(g <= 0.0)) for g in gaps)
            for sweep, g in zip(sampled, gaps, strict=True):
                intrusion = max(intrusion, float(np.max(self.margins(sweep, bomb) - g)))
        struck = sum(any(bool(np.any(self.gaps(sweep, o) <= 0.0)) for sweep in sampled)
                     for o in objects if not o.is_bomb and o.fruit_id in too_close)
        return Harm(touched, len(bombs), round(intrusion, 2), struck, len(too_close))

    def strikes_target_early(self, sweep: BladeSweep, prediction: FruitPrediction, cut_time_s: float) -> bool:
        """True when the blade comes too close to the fruit it is swinging at before the cut (see
        ``too_close_to_target``)."""
        return bool(np.any(self.too_close_to_target(sweep, prediction, cut_time_s)))

    def too_close_to_target(self, sweep: BladeSweep, prediction: FruitPrediction, cut_time_s: float) -> np.ndarray:
        """Per sample of ``sweep``, whether the blade is within ``TARGET_CLEARANCE_M`` of the fruit it is
        swinging at before the last ``TARGET_CLEARANCE_CUTOFF_S`` of the approach, plus 2σ of the fruit's
        centre where that sample is within ``TARGET_UNCERTAINTY_HORIZON_S`` of the track's last frame."""
        before = sweep.times < cut_time_s - TARGET_CLEARANCE_CUTOFF_S
        if not np.any(before):
            return before
        near = before & (sweep.times - prediction.reference_time_s <= TARGET_UNCERTAINTY_HORIZON_S)
        margin = TARGET_CLEARANCE_M + np.where(near, self.uncertainty(sweep.times, prediction), 0.0)
        return before & (self.gaps(sweep, prediction) < margin)
