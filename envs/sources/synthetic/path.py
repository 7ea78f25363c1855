"""Driving-like camera paths for the synthetic source.

A path is generated in two independent parts, both deterministic in the seed:

- a speed profile in time: cruise phases at 4-15 m/s joined by smooth (raised-cosine) speed ramps,
  with a stop every 35-80 s that holds the car still for 1-3.5 s;
- a heading profile in arc length: straight stretches joined by turns whose heading follows a
  quintic smoothstep, so the curvature rises and falls smoothly (clothoid-like), each turn at
  least as wide as the speed there allows (lateral acceleration <= 2.5 m/s^2).

The heading stays within +-45 degrees of the initial direction. With the camera's horizontal
field of view (about +-41 degrees at fx = 0.58 W) no ray ever points backwards along the initial
direction, so the world's forward coordinate z is monotonic along the path and the scene placed
beside one stretch of road can never block a later one.

World frame: x right, y down, z forward, the first camera at the origin looking along +z (the
camera convention, as KITTI's ground truth). The ground is the plane y = ``CAMERA_HEIGHT``.
Pitch follows braking and road noise, roll the lateral acceleration; both vanish with the speed,
so a stopped car's camera is exactly still (identical frames, which the auto-mask must handle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CAMERA_HEIGHT", "DrivingPath", "PathConfig"]

#: Height of the camera above the ground plane (m), as KITTI's.
CAMERA_HEIGHT = 1.65


@dataclass(frozen=True)
class PathConfig:
    """Parameters of the driving-like path (SI units: m, s, rad)."""

    fps: float = 10.0
    cruise_speed: tuple[float, float] = (4.0, 15.0)
    cruise_duration: tuple[float, float] = (3.0, 12.0)
    acceleration: tuple[float, float] = (0.6, 2.0)
    stop_interval: tuple[float, float] = (35.0, 80.0)
    stop_duration: tuple[float, float] = (1.0, 3.5)
    max_heading: float = np.radians(45.0)
    min_turn: float = np.radians(6.0)
    straight: tuple[float, float] = (25.0, 160.0)
    turn_radius: tuple[float, float] = (18.0, 90.0)
    max_lateral_acceleration: float = 2.5
    pitch_noise: float = np.radians(0.4)
    roll_noise: float = np.radians(0.3)
    pitch_per_acceleration: float = np.radians(0.25)  # per m/s^2 of longitudinal acceleration
    roll_per_acceleration: float = np.radians(0.3)  # per m/s^2 of lateral acceleration
    bob: float = 0.02


#: Arc-length resolution of the stored centre line (m) and time step of the speed integration (s).
_DS = 0.25
_DT = 0.01
#: The centre line extends this far before the first and after the last frame (m), so that the
#: scene is defined around and ahead of every camera position.
PATH_BEFORE = 300.0
PATH_AFTER = 650.0


def _smootherstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, amplitude: float) -> np.ndarray:
    """A sum of four sinusoids of 0.05-0.6 Hz with unit RMS, times ``amplitude``."""
    freqs = rng.uniform(0.05, 0.6, 4)
    phases = rng.uniform(0.0, 2.0 * np.pi, 4)
    weights = rng.uniform(0.5, 1.0, 4)
    weights /= np.sqrt(0.5 * np.sum(weights**2))
    return amplitude * np.sum(weights[:, None] * np.sin(2.0 * np.pi * freqs[:, None] * t[None] + phases[:, None]), 0)


def _rotation(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Camera-to-world rotations R_y(yaw) R_x(pitch) R_z(roll), ``[N, 3, 3]``.

    yaw > 0 turns right (the forward axis towards +x), pitch > 0 looks up, roll about the view axis.
    """
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    one, zero = np.ones_like(yaw), np.zeros_like(yaw)
    ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1), np.stack([-sy, zero, cy], -1)], -2)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cp, -sp], -1), np.stack([zero, sp, cp], -1)], -2)
    rz = np.stack([np.stack([cr, -sr, zero], -1), np.stack([sr, cr, zero], -1), np.stack([zero, zero, one], -1)], -2)
    return ry @ rx @ rz


class DrivingPath:
    """A smooth 10 Hz driving trajectory and the road centre line it follows.

    Args:
        seed: makes everything deterministic.
        num_frames: number of frames (>= 1).
        config: the path parameters.

    Attributes:
        poses: ``[N, 4, 4]`` float64 camera-to-world poses of the frames.
        times: ``[N]`` seconds, ``i / fps``.
        speeds: ``[N]`` m/s.
        arc: ``[N]`` arc length (m) of each frame along the centre line (0 at frame 0).
        line_s, line_xz, line_heading: the centre line sampled every 0.25 m of arc length
            (``[M]``, ``[M, 2]`` as world (x, z), ``[M]`` heading in rad), from 300 m before the
            first frame to 650 m after the last.
    """

    def __init__(self, seed: int, num_frames: int, config: PathConfig = PathConfig()) -> None:
        if num_frames < 1:
            raise ValueError(f"num_frames: expected at least 1 frame, got {num_frames}")
        self.config = config
        rng = np.random.default_rng([int(seed), 0x5EED])
        duration = (num_frames - 1) / config.fps
        t_fine, v_fine, a_fine = self._speed_profile(rng, duration + 1.0)
        s_fine = np.concatenate([[0.0], np.cumsum(0.5 * (v_fine[1:] + v_fine[:-1]) * _DT)])
        total = float(s_fine[-1])

        self.line_s = np.arange(-PATH_BEFORE, total + PATH_AFTER + _DS, _DS)
        events = self._turns(rng, total + PATH_AFTER, s_fine, v_fine)
        heading, curvature = self._heading(self.line_s, events)
        direction = np.stack([np.sin(heading), np.cos(heading)], -1)
        steps = 0.5 * (direction[1:] + direction[:-1]) * _DS
        xz = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, 0)])
        origin = int(round(PATH_BEFORE / _DS))
        self.line_xz = xz - xz[origin]
        self.line_heading = heading

        self.times = np.arange(num_frames) / config.fps
        self.speeds = np.interp(self.times, t_fine, v_fine)
        self.arc = np.interp(self.times, t_fine, s_fine)
        accel = np.interp(self.times, t_fine, a_fine)
        yaw = np.interp(self.arc, self.line_s, heading)
        lateral = self.speeds**2 * np.interp(self.arc, self.line_s, curvature)
        # Road noise scales with speed, so a stopped car is perfectly still.
        motion = np.clip(self.speeds / 5.0, 0.0, 1.0)
        pitch = motion * _smooth_noise(rng, self.times, config.pitch_noise) + config.pitch_per_acceleration * accel
        roll = motion * _smooth_noise(rng, self.times, config.roll_noise) + config.roll_per_acceleration * lateral
        bob = motion * _smooth_noise(rng, self.times, config.bob)

        position = np.zeros((num_frames, 3))
        position[:, 0] = np.interp(self.arc, self.line_s, self.line_xz[:, 0])
        position[:, 1] = -bob
        position[:, 2] = np.interp(self.arc, self.line_s, self.line_xz[:, 1])
        self.poses = np.zeros((num_frames, 4, 4))
        self.poses[:, :3, :3] = _rotation(yaw, pitch, roll)
        self.poses[:, :3, 3] = position
        self.poses[:, 3, 3] = 1.0

    @property
    def length(self) -> float:
        """Path length (m) travelled between the first and the last frame."""
        return float(self.arc[-1])

    def centre_line(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line points ``[..., 2]`` (world x, z) and headings ``[...]`` at arc lengths ``s``."""
        s = np.asarray(s, dtype=np.float64)
        x = np.interp(s, self.line_s, self.line_xz[:, 0])
        z = np.interp(s, self.line_s, self.line_xz[:, 1])
        return np.stack([x, z], -1), np.interp(s, self.line_s, self.line_heading)

    def _speed_profile(self, rng: np.random.Generator, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Speed and acceleration on a 0.01 s grid: ramps between cruise phases and stops."""
        cfg = self.config
        starts, lengths, v_from, v_to, holds = [], [], [], [], []
        t, v = 0.0, float(rng.uniform(cfg.cruise_speed[0], 0.8 * cfg.cruise_speed[1]))
        next_stop = float(rng.uniform(0.3, 1.0) * cfg.stop_interval[1])
        while t <= duration:
            if t >= next_stop:
                target, hold = 0.0, float(rng.uniform(*cfg.stop_duration))
                next_stop = t + float(rng.uniform(*cfg.stop_interval))
            else:
                target, hold = float(rng.uniform(*cfg.cruise_speed)), float(rng.uniform(*cfg.cruise_duration))
            ramp = abs(target - v) / float(rng.uniform(*cfg.acceleration))
            starts.append(t)
            lengths.append(max(ramp, 1e-9))
            v_from.append(v)
            v_to.append(target)
            holds.append(hold)
            t, v = t + ramp + hold, target
        starts_a, lengths_a = np.array(starts), np.array(lengths)
        v_from_a, v_to_a = np.array(v_from), np.array(v_to)
        t_fine = np.arange(0.0, duration + _DT, _DT)
        k = np.searchsorted(starts_a, t_fine, side="right") - 1
        phase = np.clip((t_fine - starts_a[k]) / lengths_a[k], 0.0, 1.0)
        v_fine = v_from_a[k] + (v_to_a[k] - v_from_a[k]) * 0.5 * (1.0 - np.cos(np.pi * phase))
        ramping = phase < 1.0
        a_fine = np.where(ramping, (v_to_a[k] - v_from_a[k]) * 0.5 * np.pi / lengths_a[k] * np.sin(np.pi * phase), 0.0)
        return t_fine, v_fine, a_fine

    def _turns(self, rng: np.random.Generator, end: float, s_fine: np.ndarray, v_fine: np.ndarray) -> np.ndarray:
        """Turn events ``[K, 3]``: (start arc length, heading change, arc length of the turn)."""
        cfg = self.config
        events = []
        heading, s = 0.0, float(rng.uniform(20.0, 60.0))
        while s < end:
            target = float(rng.uniform(-cfg.max_heading, cfg.max_heading))
            change = target - heading
            if abs(change) < cfg.min_turn:
                continue
            # Widen the turn until the fastest speed met within it keeps the lateral acceleration low.
            radius = float(rng.uniform(*cfg.turn_radius))
            for _ in range(3):
                length = 1.875 * abs(change) * radius  # peak curvature of the smootherstep: 1.875 |change| / length
                inside = (s_fine >= s) & (s_fine <= s + length)
                v_max = float(v_fine[inside].max()) if inside.any() else float(v_fine[-1])
                radius = max(radius, v_max**2 / cfg.max_lateral_acceleration)
            length = 1.875 * abs(change) * radius
            events.append((s, change, length))
            heading = target
            s += length + float(rng.uniform(*cfg.straight))
        return np.array(events, dtype=np.float64).reshape(-1, 3)

    @staticmethod
    def _heading(s: np.ndarray, events: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Heading and curvature (1/m) along the arc lengths ``s`` from the turn events."""
        heading = np.zeros_like(s)
        curvature = np.zeros_like(s)
        for start, change, length in events:
            x = (s - start) / length
            heading += change * _smootherstep(x)
            inside = (x > 0.0) & (x < 1.0)
            xi = x[inside]
            curvature[inside] += change / length * 30.0 * xi * xi * (1.0 - xi) ** 2
        return heading, curvature
