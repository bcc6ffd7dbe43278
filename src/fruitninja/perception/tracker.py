"""Multi-fruit ballistic tracker: detections associated across frames, each track's flight fitted with
gravity known.

Each track keeps all its observations (t, p_W, σ). Its state at reference time t_r (its latest
observation) is the weighted least-squares solution of p(t) = p0 + v0 (t − t_r) + ½ g (t − t_r)², which
is linear in (p0, v0); the covariance of (p0, v0) comes from the same normal equations. Association is
a gated minimum-cost assignment (``scipy.optimize.linear_sum_assignment``) between the tracks'
predicted positions and the detections. W frame, metres, seconds.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from fruitninja.perception.config import PerceptionConfig
from fruitninja.perception.detectors import Detection
from fruitninja.planning.types import GRAVITY_W, FruitPrediction

NEW_TRACK_MIN_COVERAGE = 0.5
"""A detection starts a new track only if it shows at least this fraction of a whole fruit's disc (or
touches the image border): a cut half or a sliver beside the katana is not a new fruit."""

FRAGMENT_DISTANCE_RADII = 3.0
"""A new track born this close (in radii) to an established track is a piece of it (a cut fruit's
half): it is never published, and neither is its parent any more."""

MAX_RMS_SIGMAS = 4.0
"""A track whose fit residual exceeds this many detection sigmas (plus 5 mm) does not fly ballistically
(an association error, or something that is not a free fruit) and is not published."""


@dataclass
class Track:
    """One tracked fruit: its observations (times s, positions W m, sigmas m) and bookkeeping."""

    track_id: int
    times: list[float] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    sigmas: list[float] = field(default_factory=list)
    fragment: bool = False

    @property
    def observations(self) -> int:
        return len(self.times)

    @property
    def last_time(self) -> float:
        return self.times[-1]

    def add(self, time_s: float, position_W: np.ndarray, sigma_m: float) -> None:
        self.times.append(float(time_s))
        self.positions.append(np.asarray(position_W, float))
        self.sigmas.append(float(sigma_m))

    def fit(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Position and velocity in W at the last observation (m, m/s), their 6×6 covariance, and the
        weighted RMS residual (m). With one observation the velocity is unknown (zero, huge variance)."""
        t = np.asarray(self.times)
        p = np.asarray(self.positions)
        if len(t) == 1:
            return p[0], np.zeros(3), np.diag([self.sigmas[0] ** 2] * 3 + [1e4] * 3), 0.0
        tau = t - t[-1]
        weight = 1.0 / np.asarray(self.sigmas) ** 2
        # Remove the known gravity term; what is left is linear in (p0, v0), the same for each axis.
        y = p - 0.5 * GRAVITY_W * tau[:, None] ** 2
        design = np.column_stack([np.ones_like(tau), tau])
        normal = design.T @ (weight[:, None] * design)
        inverse = np.linalg.inv(normal)
        solution = inverse @ (design.T @ (weight[:, None] * y))  # rows: p0, v0
        residual = y - design @ solution
        chi_square = float(np.sum(weight[:, None] * residual**2))
        rms = float(np.sqrt(chi_square / np.sum(weight) / 3.0))
        # Trust the detections' sigmas unless the residuals say they were optimistic.
        scale = max(1.0, chi_square / (3 * len(t) - 6)) if len(t) > 2 else 1.0
        covariance = scale * np.kron(inverse, np.eye(3))  # ordering (p_x, p_y, p_z, v_x, v_y, v_z)
        return solution[0], solution[1], covariance, rms

    def predict(self, time_s: float) -> tuple[np.ndarray, float]:
        """Predicted position in W (m) at ``time_s`` and its standard deviation (m, root of the trace)."""
        p0, v0, covariance, _ = self.fit()
        dt = time_s - self.last_time
        transfer = np.hstack([np.eye(3), dt * np.eye(3)])
        spread = float(np.sqrt(max(np.trace(transfer @ covariance @ transfer.T), 0.0)))
        return p0 + v0 * dt + 0.5 * GRAVITY_W * dt * dt, spread


class BallisticTracker:
    """Associates each frame's detections with tracks and fits their ballistic flights.

    ``radius_m``: the fruit radius (m); ``config``: gates, publication and drop rules.
    """

    def __init__(self, radius_m: float, config: PerceptionConfig):
        self.radius_m = float(radius_m)
        self.config = config
        self.tracks: list[Track] = []
        self._ids = itertools.count()

    def update(self, time_s: float, detections: list[Detection]) -> None:
        """Fold in the detections of the image taken at sim time ``time_s`` (s)."""
        self.tracks = [track for track in self.tracks if time_s - track.last_time <= self.config.max_coast_s]
        unmatched = list(range(len(detections)))
        if self.tracks and detections:
            centres = np.array([d.center_W for d in detections])
            predicted, gates = [], []
            for track in self.tracks:
                position, spread = track.predict(time_s)
                dt = time_s - track.last_time
                if track.observations == 1:  # velocity unknown: anything a fruit could fly
                    gate = self.config.gate_m + self.config.max_speed_mps * dt
                else:
                    gate = self.config.gate_m + 3.0 * spread
                predicted.append(position)
                gates.append(gate)
            distance = np.linalg.norm(np.asarray(predicted)[:, None, :] - centres[None, :, :], axis=2)
            allowed = distance <= np.asarray(gates)[:, None]
            cost = np.where(allowed, distance, 1e6)
            rows, cols = linear_sum_assignment(cost)
            matched = set()
            for row, col in zip(rows, cols, strict=True):
                if allowed[row, col]:
                    detection = detections[col]
                    self.tracks[row].add(time_s, detection.center_W, detection.sigma_m)
                    matched.add(col)
            unmatched = [i for i in unmatched if i not in matched]
        for index in unmatched:
            detection = detections[index]
            if not (detection.coverage >= NEW_TRACK_MIN_COVERAGE or detection.on_border
                    or np.isnan(detection.coverage)):
                continue
            track = Track(next(self._ids))
            track.add(time_s, detection.center_W, detection.sigma_m)
            self._mark_fragment(track, time_s)
            self.tracks.append(track)

    def _mark_fragment(self, new: Track, time_s: float) -> None:
        for track in self.tracks:
            if track.observations >= self.config.min_observations and track.last_time < time_s:
                position, _ = track.predict(time_s)
                if np.linalg.norm(position - new.positions[0]) < FRAGMENT_DISTANCE_RADII * self.radius_m:
                    new.fragment = track.fragment = True

    def predictions(self, radius_m: float | None = None) -> list[FruitPrediction]:
        """Ballistic predictions of every track that is trustworthy: enough observations, seen
        recently, flying ballistically, not a fragment of a cut fruit. ``fruit_id`` is the track id."""
        published = []
        for track in self.tracks:
            if track.fragment or track.observations < self.config.min_observations:
                continue
            p0, v0, covariance, rms = track.fit()
            if rms > MAX_RMS_SIGMAS * float(np.median(track.sigmas)) + 0.005:
                continue
            published.append(FruitPrediction(
                fruit_id=track.track_id, reference_time_s=track.last_time, position_W=p0, velocity_W=v0,
                covariance=covariance, radius_m=self.radius_m if radius_m is None else radius_m,
                observations=track.observations))
        return published
