"""Multi-object ballistic tracker: detections (from any number of cameras) associated across frames, each
track's flight fitted with gravity known, robust to bad frames, told what the blade has cut.

Each track keeps its observations (t, centre in W, 3×3 covariance). Its state at reference time t_r (its
latest observation) is the generalised least-squares solution of c_i = p0 + v0 τ_i + ½ g τ_i², τ_i = t_i − t_r,
weighted by each observation's inverse covariance (a camera's noise, long along its viewing ray, weighs its
observations), which is linear in (p0, v0); the 6×6 covariance of (p0, v0) is the inverse of the normal
matrix, scaled up when the residuals say the detections' covariances were optimistic. Observations farther
than ``perception.outlier_sigmas`` (Mahalanobis) from the fit are left out of it and readmitted once they
fit, so one half-hidden blob or wrong association cannot throw a track off. Association is a gated
minimum-cost assignment (``scipy.optimize.linear_sum_assignment``) between the tracks' predicted positions
and one camera's detections.

Each track's kind is the vote of its detections (weighted by how sure each was); its centres are refitted
to that kind's radius. Cut events (``CutEvent``) tell the tracker what was cut: the track of a sliced
fruit, and every new track born near its path afterwards, are pieces, not fruit to plan for. A bumped
object's track starts over (its flight changed).

The tracker is an immutable value (``update`` returns a new tracker), so Drake's state copies are free.
W frame, metres, seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from fruitninja.perception.config import PerceptionConfig
from fruitninja.perception.detection import Detection, KindModel
from fruitninja.planning.types import GRAVITY_W, CutEvent, FruitPrediction

NEW_TRACK_MIN_COVERAGE = 0.5
"""A detection starts a new track only if it shows at least this fraction of a whole object's disc (or
touches the image border): a cut half or a sliver beside the katana is not a new object."""

DUPLICATE_DISTANCE_RADII = 2.0
"""A detection this close (in radii) to a track's predicted centre starts no new track: it is a second
blob of an object already tracked (split by the blade in front of it)."""

MIN_INLIER_SHARE = 0.6
"""A track is published only while its fit keeps at least this share of its observations: a path most
observations disagree with is not a free flight."""

MAX_RMS_SIGMAS = 4.0
"""A track whose inliers' RMS residual exceeds this many times their RMS detection sigma (plus 5 mm) does not
fly ballistically (an association error, or something that is not a free object) and is not published.
The RMS of the sigmas, not their median: an object launched far from the camera is seen with a large
sigma at first and a small one once near, and the first observations' residuals, as large as their
sigmas, would otherwise hold back a good track against the near ones' median for a second or more."""

OUTLIER_ROUNDS = 3
"""Most observations left out (or readmitted) per update of a track's fit."""

PIECE_SPREAD_MPS = 1.5
"""How fast the pieces of a cut fruit may move away from its uncut path (m/s): the separation the cut
gives them, their spin, and a margin. A new track born within this reach (plus two radii) of a cut
fruit's path is a piece of it."""

PIECE_WINDOW_S = 2.0
"""New tracks are checked against a cut for this long after it (s); by then its pieces have left."""

CUT_MATCH_M = 0.1
"""A cut event belongs to the track whose centre was within its radius plus this (m) of the cut point."""

CHI2_3_MEDIAN = 2.3660
"""Median of the chi-square distribution with 3 degrees of freedom: the expected median squared
Mahalanobis residual of a 3-D observation whose covariance is right."""


@dataclass(frozen=True)
class Observation:
    """One detection folded into a track at sim time ``time_s`` (s); ``information`` is the inverse of the
    detection's covariance (1/m²)."""

    time_s: float
    detection: Detection
    information: np.ndarray


@dataclass(frozen=True)
class TrackFit:
    """A track's fitted flight: position and velocity in W at ``reference_time_s`` (m, m/s), their 6×6
    covariance (m², m²/s, m²/s²; ordering p_x, p_y, p_z, v_x, v_y, v_z), which observations the fit kept,
    the chi-square scale it applied (≥ 1), the inliers' RMS residual (m), and the kind, bomb flag and radius
    (m) the votes chose."""

    reference_time_s: float
    position_W: np.ndarray
    velocity_W: np.ndarray
    covariance: np.ndarray
    inliers: tuple[bool, ...]
    scale: float
    rms_m: float
    kind: str
    is_bomb: bool
    radius_m: float

    @property
    def inlier_count(self) -> int:
        return int(sum(self.inliers))

    def predict(self, time_s: float) -> tuple[np.ndarray, float]:
        """Predicted centre in W (m) at ``time_s`` and its standard deviation (m, root of the trace)."""
        dt = time_s - self.reference_time_s
        transfer = np.hstack([np.eye(3), dt * np.eye(3)])
        spread = float(np.sqrt(max(np.trace(transfer @ self.covariance @ transfer.T), 0.0)))
        return self.position_W + self.velocity_W * dt + 0.5 * GRAVITY_W * dt * dt, spread


@dataclass(frozen=True)
class Track:
    """One tracked object: its observations in time order and its fit. ``cut_time_s`` is set once the blade
    cut it (sim time, s); ``piece_of`` is the track id of the fruit it is a piece of."""

    track_id: int
    observations: tuple[Observation, ...]
    fit: TrackFit
    cut_time_s: float | None = None
    piece_of: int | None = None
    # The last frame (sim time, s) that could not have seen it: its prediction outside every camera's view.
    out_of_view_s: float = -math.inf

    @property
    def last_time(self) -> float:
        return self.observations[-1].time_s

    def missed_for(self, time_s: float) -> float:
        """How long (s) before ``time_s`` the track has gone unseen in frames that could have seen it."""
        return time_s - max(self.last_time, self.out_of_view_s)

    @property
    def is_piece(self) -> bool:
        """True for a fruit already cut and for the pieces of one."""
        return self.cut_time_s is not None or self.piece_of is not None


@dataclass(frozen=True)
class CutMark:
    """Where a sliced fruit's centre was at its cut (W, m, m/s, sim time s) and its radius (m): its pieces'
    centre of mass keeps that flight."""

    track_id: int
    time_s: float
    position_W: np.ndarray
    velocity_W: np.ndarray
    radius_m: float

    def reach_m(self, time_s: float) -> float:
        """How far (m) from the uncut path a piece may be at ``time_s``."""
        return 2.0 * self.radius_m + PIECE_SPREAD_MPS * max(time_s - self.time_s, 0.0) + 0.05

    def path_at(self, time_s: float) -> np.ndarray:
        """Where the uncut fruit's centre would be at ``time_s`` (W, m)."""
        dt = time_s - self.time_s
        return self.position_W + self.velocity_W * dt + 0.5 * GRAVITY_W * dt * dt


def fit_flight(observations: tuple[Observation, ...], radius_m: float, previous_inliers: tuple[bool, ...],
               outlier_sigmas: float, kind: str = "", is_bomb: bool = False) -> TrackFit:
    """The robust ballistic fit of ``observations`` (centres refitted to ``radius_m``, m).

    Starts from ``previous_inliers`` (observations beyond them start as inliers), then up to
    ``OUTLIER_ROUNDS`` times leaves out the worst inlier farther than ``outlier_sigmas`` (Mahalanobis,
    relative to the robust scale of the residuals) or readmits outliers that fit again. With one
    observation the velocity is unknown (zero, huge variance).
    """
    t = np.array([o.time_s for o in observations])
    centres = np.array([o.detection.centre_for_radius(radius_m) for o in observations])
    information = np.array([o.information for o in observations])
    if len(t) == 1:
        covariance = np.zeros((6, 6))
        covariance[:3, :3] = np.linalg.inv(information[0])
        covariance[3:, 3:] = 1e4 * np.eye(3)
        return TrackFit(t[0], centres[0], np.zeros(3), covariance, (True,), 1.0, 0.0, kind, is_bomb, radius_m)
    tau = t - t[-1]
    # Remove the known gravity term; what is left is linear in (p0, v0).
    y = centres - 0.5 * GRAVITY_W * tau[:, None] ** 2
    inliers = np.ones(len(t), dtype=bool)
    inliers[:len(previous_inliers)] = previous_inliers
    if inliers.sum() < 2:
        inliers[:] = True
    for _ in range(OUTLIER_ROUNDS + 1):
        solution, normal_inverse = _solve_flight(tau[inliers], y[inliers], information[inliers])
        residual = y - solution[0] - tau[:, None] * solution[1]
        squared = np.einsum("ni,nij,nj->n", residual, information, residual)
        dof = 3 * int(inliers.sum()) - 6
        scale = max(1.0, float(np.median(squared[inliers])) / CHI2_3_MEDIAN) if dof > 0 else 1.0
        limit = outlier_sigmas**2 * scale
        worst = int(np.argmax(np.where(inliers, squared, -1.0)))
        returning = ~inliers & (squared <= limit)
        if inliers[worst] and squared[worst] > limit and inliers.sum() > 3:
            inliers[worst] = False
        elif returning.any():
            inliers |= returning
        else:
            break
    solution, normal_inverse = _solve_flight(tau[inliers], y[inliers], information[inliers])
    residual = (y - solution[0] - tau[:, None] * solution[1])[inliers]
    squared = np.einsum("ni,nij,nj->n", residual, information[inliers], residual)
    dof = 3 * int(inliers.sum()) - 6
    # Trust the detections' covariances unless the residuals say they were optimistic.
    scale = max(1.0, float(squared.sum()) / dof) if dof > 0 else 1.0
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1)) / 3.0))
    return TrackFit(float(t[-1]), solution[0], solution[1], scale * normal_inverse, tuple(inliers.tolist()),
                    scale, rms, kind, is_bomb, radius_m)


def _solve_flight(tau: np.ndarray, y: np.ndarray, information: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p0, v0) as rows of a (2, 3) array and the inverse (6×6) of the normal matrix of the generalised
    least squares y_i = p0 + τ_i v0 with weights ``information`` (n, 3, 3)."""
    w0 = information.sum(axis=0)
    w1 = np.einsum("n,nij->ij", tau, information)
    w2 = np.einsum("n,nij->ij", tau * tau, information)
    normal = np.block([[w0, w1], [w1, w2]])
    rhs = np.concatenate([np.einsum("nij,nj->i", information, y), np.einsum("n,nij,nj->i", tau, information, y)])
    inverse = np.linalg.inv(normal + 1e-12 * np.eye(6))
    return (inverse @ rhs).reshape(2, 3), inverse


@dataclass(frozen=True)
class BallisticTracker:
    """Associates each frame's detections with tracks and fits their ballistic flights (immutable).

    ``config``: gates, publication and drop rules; ``kinds``: the kinds the detections may name (their
    radii), empty when the detector names none.
    """

    config: PerceptionConfig
    kinds: tuple[KindModel, ...] = ()
    tracks: tuple[Track, ...] = ()
    next_id: int = 0
    cuts_seen: int = 0
    cut_marks: tuple[CutMark, ...] = ()
    _radius_of: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        if not self._radius_of:
            self._radius_of.update({kind.name: kind.radius_m for kind in self.kinds})

    def __deepcopy__(self, memo):
        # Immutable by convention: Drake copies abstract state on every update, and sharing is safe.
        return self

    # -- frames ------------------------------------------------------------------------------------
    def update(self, time_s: float, detections: list[Detection],
               sees: Callable[[np.ndarray, float], bool] | None = None) -> BallisticTracker:
        """The tracker after the detections of one camera's image taken at sim time ``time_s`` (s).

        ``sees(centre_W, radius_m)`` says whether any camera of the rig could see a sphere there (None: every
        track is taken as in view). A track left unseen by this image while its prediction is out of every
        view is not missed: it coasts (see ``PerceptionConfig.max_coast_out_of_view_s``).
        """
        config = self.config
        tracks = [track for track in self.tracks if track.missed_for(time_s) <= config.max_coast_s
                  and time_s - track.last_time <= max(config.max_coast_s, config.max_coast_out_of_view_s)]
        unmatched = list(range(len(detections)))
        predicted = [track.fit.predict(time_s) for track in tracks]
        if tracks and detections:
            centres = np.array([d.center_W for d in detections])
            gates = []
            for track, (_, spread) in zip(tracks, predicted, strict=True):
                dt = time_s - track.last_time
                if len(track.observations) == 1:  # velocity unknown: anything an object could fly
                    gates.append(self.config.gate_m + self.config.max_speed_mps * dt)
                else:
                    gates.append(self.config.gate_m + 3.0 * spread)
            positions = np.array([p for p, _ in predicted])
            distance = np.linalg.norm(positions[:, None, :] - centres[None, :, :], axis=2)
            allowed = distance <= np.asarray(gates)[:, None]
            # A bomb's blob goes to a bomb's track, a fruit's to a fruit's, unless nothing else fits.
            mismatch = np.array([[track.fit.is_bomb != d.is_bomb for d in detections] for track in tracks])
            cost = np.where(allowed, distance + np.where(mismatch, np.asarray(gates)[:, None], 0.0), 1e6)
            rows, cols = linear_sum_assignment(cost)
            matched = set()
            for row, col in zip(rows, cols, strict=True):
                if allowed[row, col]:
                    tracks[row] = self._extended(tracks[row], time_s, detections[col])
                    matched.add(col)
            unmatched = [i for i in unmatched if i not in matched]
        if sees is not None:
            for index, (track, (position, _)) in enumerate(zip(tracks, predicted, strict=True)):
                if track.last_time < time_s and not sees(position, track.fit.radius_m):
                    tracks[index] = replace(track, out_of_view_s=time_s)
        next_id = self.next_id
        for index in unmatched:
            detection = detections[index]
            if not (detection.coverage >= NEW_TRACK_MIN_COVERAGE or detection.on_border
                    or np.isnan(detection.coverage)):
                continue
            radius = self._radius(detection)
            if any(np.linalg.norm(p - detection.center_W) < DUPLICATE_DISTANCE_RADII * radius for p, _ in predicted):
                continue
            track = self._new_track(next_id, time_s, detection)
            next_id += 1
            tracks.append(track)
        return replace(self, tracks=tuple(tracks), next_id=next_id)

    def _radius(self, detection: Detection) -> float:
        radius = self._radius_of.get(detection.kind, detection.radius_m)
        return radius if math.isfinite(radius) else 0.075

    def _observation(self, time_s: float, detection: Detection) -> Observation:
        return Observation(float(time_s), detection, np.linalg.inv(detection.covariance_W))

    def _new_track(self, track_id: int, time_s: float, detection: Detection) -> Track:
        observations = (self._observation(time_s, detection),)
        track = Track(track_id, observations, self._fit(observations, ()))
        for mark in self.cut_marks:
            if (0.0 <= time_s - mark.time_s <= PIECE_WINDOW_S
                    and np.linalg.norm(detection.center_W - mark.path_at(time_s)) <= mark.reach_m(time_s)):
                return replace(track, piece_of=mark.track_id)
        return track

    def _extended(self, track: Track, time_s: float, detection: Detection) -> Track:
        observations = (*track.observations, self._observation(time_s, detection))
        track = replace(track, observations=observations, fit=self._fit(observations, track.fit.inliers))
        if track.piece_of is not None and not self._flies_as_piece(track):
            track = replace(track, piece_of=None)
        return track

    def _flies_as_piece(self, track: Track) -> bool:
        """Whether a track born near a cut fruit's path (``piece_of``) flies as a piece of a cut fruit. Until its
        fit has ``min_observations`` inliers, yes; then it is an object launched through that space after
        the cut, and no piece, if for every cut that its birth could be a piece of (``PIECE_WINDOW_S``) it
        rises faster than the cut fruit's path by more than ``PIECE_SPREAD_MPS`` and its flight, traced back
        to the cut, was not where the fruit was cut (each plus 3σ of the fit).

        Told a piece at birth, such an object would never be published: a bomb unseen, a fruit never
        planned for. A piece knocked about by the blade or the arm after the cut may fly anywhere, but it
        falls: only a rising object is taken off the pieces."""
        fit = track.fit
        if fit.inlier_count < self.config.min_observations:
            return True
        born_s = track.observations[0].time_s
        for mark in self.cut_marks:
            if not 0.0 <= born_s - mark.time_s <= PIECE_WINDOW_S:
                continue
            path_vz = mark.velocity_W[2] + GRAVITY_W[2] * (fit.reference_time_s - mark.time_s)
            sigma_vz = math.sqrt(max(float(fit.covariance[5, 5]), 0.0))
            if fit.velocity_W[2] - path_vz <= PIECE_SPREAD_MPS + 3.0 * sigma_vz:
                return True
            centre, spread = fit.predict(mark.time_s)
            if float(np.linalg.norm(centre - mark.position_W)) <= mark.reach_m(mark.time_s) + 3.0 * spread:
                return True
        return False

    def _fit(self, observations: tuple[Observation, ...], previous_inliers: tuple[bool, ...]) -> TrackFit:
        kind, is_bomb, radius = self._vote(observations, previous_inliers)
        return fit_flight(observations, radius, previous_inliers, self.config.outlier_sigmas, kind, is_bomb)

    def _vote(self, observations: tuple[Observation, ...],
              inliers: tuple[bool, ...]) -> tuple[str, bool, float]:
        """The kind, bomb flag and radius (m) the observations (the inliers among them) vote for."""
        votes: dict[tuple[str, bool], float] = {}
        for index, observation in enumerate(observations):
            if index < len(inliers) and not inliers[index]:
                continue
            d = observation.detection
            key = (d.kind, d.is_bomb)
            votes[key] = votes.get(key, 0.0) + max(d.kind_confidence, 1e-3)
        bomb_votes = sum(v for (_, bomb), v in votes.items() if bomb)
        is_bomb = bomb_votes > sum(votes.values()) - bomb_votes
        candidates = {key: v for key, v in votes.items() if key[1] == is_bomb}
        kind = max(sorted(candidates), key=lambda key: candidates[key])[0]
        last = observations[-1].detection
        radius = self._radius_of.get(kind, last.radius_m)
        return kind, is_bomb, radius if math.isfinite(radius) else 0.075

    # -- what was cut --------------------------------------------------------------------------------
    def fold_cuts(self, events: tuple[CutEvent, ...]) -> BallisticTracker:
        """The tracker told of ``events`` (every judged blade contact so far, in time order; those already
        folded in are skipped): a sliced fruit's track is marked cut and its pieces are expected along its
        path; a bumped object's track starts over."""
        if len(events) <= self.cuts_seen:
            return self
        tracks, marks = list(self.tracks), list(self.cut_marks)
        for event in events[self.cuts_seen:]:
            index = self._track_at(tracks, event)
            if index is None:
                continue
            track = tracks[index]
            if event.outcome == "sliced":
                if track.cut_time_s is None:
                    position, _ = track.fit.predict(event.time_s)
                    velocity = track.fit.velocity_W + GRAVITY_W * (event.time_s - track.fit.reference_time_s)
                    marks.append(CutMark(track.track_id, event.time_s, position, velocity, track.fit.radius_m))
                    tracks[index] = replace(track, cut_time_s=event.time_s)
            else:  # bumped, or a bomb touched: the flight changed at the contact
                kept = tuple(o for o in track.observations if o.time_s > event.time_s)
                if kept:
                    tracks[index] = replace(track, observations=kept, fit=self._fit(kept, ()))
                else:
                    del tracks[index]
        return replace(self, tracks=tuple(tracks), cut_marks=tuple(marks), cuts_seen=len(events))

    @staticmethod
    def _track_at(tracks: list[Track], event: CutEvent) -> int | None:
        best, best_gap = None, math.inf
        for index, track in enumerate(tracks):
            if track.piece_of is not None or event.time_s < track.observations[0].time_s - 1e-9:
                continue
            position, _ = track.fit.predict(event.time_s)
            gap = np.linalg.norm(position - event.point_W) - track.fit.radius_m
            if gap < best_gap:
                best, best_gap = index, gap
        return best if best_gap <= CUT_MATCH_M else None

    # -- what is published ---------------------------------------------------------------------------
    def trustworthy(self, track: Track) -> bool:
        """True when ``track`` is published: enough observations kept by its fit, a ballistic path, and not
        a piece of a cut fruit (unless ``perception.cut_pieces``)."""
        fit = track.fit
        if track.is_piece and not self.config.cut_pieces:
            return False
        inliers = fit.inlier_count
        if inliers < self.config.min_observations or inliers < MIN_INLIER_SHARE * len(track.observations):
            return False
        sigmas = np.array([o.detection.sigma_m for o, kept in zip(track.observations, fit.inliers, strict=True)
                           if kept])
        return fit.rms_m <= MAX_RMS_SIGMAS * float(np.sqrt(np.mean(sigmas**2))) + 0.005

    def predictions(self) -> list[FruitPrediction]:
        """Ballistic predictions of every trustworthy track; ``fruit_id`` is the track id."""
        published = []
        for track in self.tracks:
            if not self.trustworthy(track):
                continue
            fit = track.fit
            published.append(FruitPrediction(
                fruit_id=track.track_id, reference_time_s=fit.reference_time_s, position_W=fit.position_W,
                velocity_W=fit.velocity_W, covariance=fit.covariance, radius_m=fit.radius_m,
                observations=fit.inlier_count, kind=fit.kind, is_bomb=fit.is_bomb, piece=track.is_piece))
        return published
