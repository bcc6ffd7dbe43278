"""Fruit launches (paper §III.2): targets within reach, launch states from the ballistic equations.

Pure numpy; world frame W (z up), metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fruitninja.planning.types import GRAVITY_W, FruitPrediction
from fruitninja.scenario import LaunchConfig

G = -float(GRAVITY_W[2])
"""Magnitude of gravity (m/s²)."""


@dataclass(frozen=True)
class Launch:
    """One fruit's flight: launched from ``position_W`` with ``velocity_W`` at ``launch_time_s``.

    The flight passes through ``target_W`` at sim time ``target_time_s`` on its descending branch.
    """

    fruit_id: int
    launch_time_s: float
    position_W: np.ndarray
    velocity_W: np.ndarray
    target_W: np.ndarray
    target_time_s: float

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Free-flight centre position (m) and velocity (m/s) in W at sim time ``t`` (s)."""
        dt = t - self.launch_time_s
        return (self.position_W + self.velocity_W * dt + 0.5 * GRAVITY_W * dt * dt,
                self.velocity_W + GRAVITY_W * dt)

    def prediction(self, radius_m: float) -> FruitPrediction:
        """The exact prediction of this flight (what an oracle knows)."""
        return FruitPrediction(fruit_id=self.fruit_id, reference_time_s=self.launch_time_s,
                               position_W=self.position_W.copy(), velocity_W=self.velocity_W.copy(),
                               radius_m=radius_m)


def minimum_vertical_speed(z_launch: float, z_target: float) -> float:
    """Least upward launch speed (m/s) that reaches height ``z_target`` from ``z_launch`` (m)."""
    return math.sqrt(2.0 * G * max(z_target - z_launch, 0.0))


def solve_launch_velocity(launch_W: np.ndarray, target_W: np.ndarray,
                          vertical_speed: float) -> tuple[np.ndarray, float]:
    """Launch velocity (m/s, W) and flight time (s) that carry a fruit from ``launch_W`` to ``target_W``.

    With the vertical launch speed given, z0 + vz·t − g t²/2 = zd is solved for the later root (the
    descending branch, paper §III.2), then vx, vy follow from the horizontal distances.
    """
    dz = target_W[2] - launch_W[2]
    discriminant = vertical_speed**2 - 2.0 * G * dz
    if discriminant < 0.0:
        raise ValueError(f"vertical speed {vertical_speed:.3f} m/s cannot reach a height {dz:.3f} m above")
    flight_time = (vertical_speed + math.sqrt(discriminant)) / G
    horizontal = (target_W[:2] - launch_W[:2]) / flight_time
    return np.array([horizontal[0], horizontal[1], vertical_speed]), flight_time


def sample_launches(config: LaunchConfig, count: int, p0_W: np.ndarray,
                    rng: np.random.Generator) -> list[Launch]:
    """Draw ``count`` launches from the distribution around ``p0_W`` (the katana origin at home, m)."""
    launches = []
    for fruit_id in range(count):
        side = rng.choice([-1.0, 1.0]) if config.both_sides else 1.0
        offset = np.array([rng.uniform(*config.target_offset_x_m),
                           side * rng.uniform(*config.target_offset_y_m),
                           rng.uniform(*config.target_offset_z_m)])
        target = np.asarray(p0_W, dtype=float) + offset
        start = np.array([rng.uniform(*config.launch_x_m), rng.uniform(*config.launch_y_m),
                          rng.uniform(*config.launch_z_m)])
        vz = minimum_vertical_speed(start[2], target[2]) + rng.uniform(*config.extra_vertical_speed_mps)
        velocity, flight_time = solve_launch_velocity(start, target, vz)
        launch_time = rng.uniform(*config.launch_time_s)
        launches.append(Launch(fruit_id=fruit_id, launch_time_s=launch_time, position_W=start,
                               velocity_W=velocity, target_W=target,
                               target_time_s=launch_time + flight_time))
    return launches
