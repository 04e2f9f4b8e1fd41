"""A driver that reads the game's state instead of its pixels: the project's ceiling reference, and a teacher.

It sees what the DDQN + DAgger report's expert saw: the track's centre line (`env.unwrapped.track`), which tiles
are visited, and the car's pose, velocity and wheels. Every frame it

- steers by pure pursuit: towards the centre line's point a look-ahead distance ahead of the car, the distance
  growing with the speed and shrinking before a corner, so it cuts no corner off the road;
- chooses a speed from the track ahead: each point's corner speed sqrt(a_lat / curvature), raised by what
  braking at a_brake over the distance to it allows; it brakes above that speed and accelerates below it;
- eases off the gas while a rear wheel spins faster than the ground under it (traction control): a spinning
  wheel has spent its grip on the road and has none left for the corner;
- with `back_for` > 0, goes back for a tile it skipped: when an unvisited tile lies a few tiles behind the car,
  it drives to that tile slowly, then resumes. That is off by default: a skipped tile costs about 20 points
  (the lap can no longer end early), and the way back, a U-turn on a road as narrow as the turning circle,
  cost more than that in the tuning seeds (runs/EXPERIMENTS.md).

`discrete(action_set)` maps its command onto a discrete action set, so that it can label states for a discrete
learner (with the `DISCRETE` settings); `soft_label` gives the same choice as a distribution over the set. The
settings were tuned by hand on seeds 1,000,000..1,000,019, the first 20 of the default test seeds;
runs/EXPERIMENTS.md also scores it on a disjoint block of 100.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Settings:
    lookahead: float = 6.0
    """pure pursuit's look-ahead at rest, in track units (a tile is about 3.5)"""
    lookahead_per_speed: float = 0.3
    """look-ahead added per unit/s of speed"""
    steer_gain: float = 2.0
    """steering command per radian between the car's heading and the look-ahead point"""
    top_speed: float = 95.0
    """speed aimed at on a straight (the car tops out near 85)"""
    lateral_accel: float = 80.0
    """a_lat: the grip a corner may use, units/s^2"""
    braking: float = 50.0
    """a_brake: the deceleration the braking distance assumes, units/s^2"""
    brake_margin: float = 5.0
    """it brakes only this far above the speed aimed at, and coasts in between"""
    wheel_slip: float = 5.0
    """units/s a rear wheel's surface may outrun the ground before the gas is cut"""
    back_for: int = 0
    """a skipped tile at most this many tiles behind the car is driven back to; farther ones are left; 0: none"""
    back_speed: float = 8.0
    """speed on the way back to a skipped tile: slow enough that the turning circle fits inside the road"""


# For discrete(): a full steer held for an action repeat overshoots a near look-ahead point, so the discretised
# expert aims farther ahead and steers more gently (tuned as Settings' defaults were, runs/EXPERIMENTS.md).
DISCRETE = Settings(lookahead=20.0, steer_gain=1.0)


class Expert:
    """Drives one env; call reset(env) after every env.reset()."""

    def __init__(self, settings: Settings = Settings()):
        self.s = settings
        self.env = self.track = None
        self.steer_sum = 0.0

    def reset(self, env) -> None:
        self.env = env.unwrapped
        self.track = self.env.track
        track = np.asarray(self.track, dtype=np.float64)
        self.points, self.heading = track[:, 2:4], track[:, 1]
        self.n = len(track)
        self.step_length = np.linalg.norm(np.roll(self.points, -1, axis=0) - self.points, axis=1)
        # curvature per unit length, smoothed over 7 points so one kinked tile does not set a corner's speed
        turn = np.abs(_wrap(np.roll(self.heading, -1) - self.heading)) / np.maximum(self.step_length, 1e-6)
        padded = np.concatenate([turn[-3:], turn, turn[:3]])
        curvature = np.convolve(padded, np.ones(7) / 7, "valid")
        self.corner_speed = np.minimum(self.s.top_speed, np.sqrt(self.s.lateral_accel / np.maximum(curvature, 1e-9)))
        self.nearest = None
        self.steer_sum = 0.0  # discrete(): the steering asked for and not yet given

    def _locate(self, position: np.ndarray) -> int:
        """The centre-line point nearest the car, searched near the last one (the track may pass close to
        itself elsewhere)."""
        if self.nearest is None:
            candidates = np.arange(self.n)
        else:
            candidates = (self.nearest + np.arange(-5, 15)) % self.n
        distance = np.linalg.norm(self.points[candidates] - position, axis=1)
        self.nearest = int(candidates[np.argmin(distance)])
        return self.nearest

    def _skipped(self, k: int) -> int | None:
        """A tile behind the car within back_for that was never visited (tile i runs from point i - 1 to i)."""
        road = self.env.road
        for back in range(self.s.back_for, 1, -1):
            i = (k - back) % self.n
            # passed, not merely not reached yet: the tile before it was visited (at the start the tiles behind
            # the car are unvisited too)
            if not road[i].road_visited and road[i - 1].road_visited:
                return i
        return None

    def command(self) -> np.ndarray:
        """(steer, gas, brake) for this frame, in CarRacing's continuous action space."""
        s, car = self.s, self.env.car
        position = np.asarray(car.hull.position, dtype=np.float64)
        speed = float(np.linalg.norm(car.hull.linearVelocity))
        k = self._locate(position)
        window = (k + np.arange(60)) % self.n
        distance = np.concatenate([[0.0], np.cumsum(self.step_length[window[:-1]])])
        target_speed = float(np.min(np.sqrt(self.corner_speed[window] ** 2 + 2 * s.braking * distance)))
        skipped = self._skipped(k)
        if skipped is not None:
            target, target_speed = self.points[skipped], min(target_speed, self.s.back_speed)
        else:
            bend = float(np.abs(_wrap(self.heading[window[1:15]] - self.heading[k])).max())
            reach = (s.lookahead + s.lookahead_per_speed * speed) / (1.0 + 1.5 * bend)
            ahead = int(np.searchsorted(distance, reach))
            target = self.points[window[min(ahead, len(window) - 1)]]
        angle = car.hull.angle
        forward = math.atan2(math.cos(angle), -math.sin(angle))  # the hull's +y axis
        error = _wrap(math.atan2(target[1] - position[1], target[0] - position[0]) - forward)
        steer = float(np.clip(-s.steer_gain * error, -1.0, 1.0))  # CarRacing's steer +1 turns clockwise
        gas = 1.0 if speed < target_speed else 0.0
        brake = 0.8 if speed > target_speed + s.brake_margin else 0.0  # 0.9 or more locks the wheels
        if brake or self._spinning():
            gas = 0.0
        return np.array([steer, gas * (0.6 if abs(steer) > 0.5 else 1.0), brake], dtype=np.float32)

    def _spinning(self) -> bool:
        for wheel in self.env.car.wheels[2:4]:
            ground = float(np.dot(wheel.linearVelocity, wheel.GetWorldVector((0, 1))))
            if wheel.omega * wheel.wheel_rad - ground > self.s.wheel_slip:
                return True
        return False

    def discrete(self, action_set, command: np.ndarray | None = None) -> int:
        """The index of action_set's action for this step's command (`command()`'s unless given): brake if it
        brakes; otherwise the steering is dithered (sigma-delta): the command's steer is added to a running
        sum, and a full left or right is taken, and subtracted, whenever the sum reaches +-1/2, else the action
        whose (steer, gas) is closest. A set with only full steers then steers as much on average as the
        command asked."""
        steer, gas, brake = self.command() if command is None else command
        actions = np.asarray(action_set, dtype=np.float64)
        if brake > 0:
            self.steer_sum = 0.0
            return int(np.argmax(actions[:, 2]))
        self.steer_sum += steer
        if abs(self.steer_sum) >= 0.5:
            index = _full_steer(actions, self.steer_sum)
            self.steer_sum -= actions[index, 0]
            return index
        return _straight(actions, gas)


def _full_steer(actions: np.ndarray, towards: float) -> int:
    return int(np.argmax(actions[:, 0] * np.sign(towards) - 10 * actions[:, 2]))


def _straight(actions: np.ndarray, gas: float) -> int:
    return int(np.argmin(np.linalg.norm(actions[:, :2] - [0.0, gas], axis=1) + 10 * actions[:, 2]))


def soft_label(command: np.ndarray, action_set) -> np.ndarray:
    """The discretised expert's choice as a distribution over action_set, with no running sum: the brake if
    the command brakes; otherwise the full steer towards the command's side with probability |steer| / that
    action's steer (at most 1) and the straight action `discrete` would take with the rest. These are the
    frequencies `discrete`'s dithering gives over a stretch of constant command, but they depend only on
    what the picture shows, where the dithered label also depends on the unseen running sum."""
    steer, gas, brake = (float(x) for x in command)
    actions = np.asarray(action_set, dtype=np.float64)
    probs = np.zeros(len(actions), dtype=np.float32)
    if brake > 0:
        probs[int(np.argmax(actions[:, 2]))] = 1.0
        return probs
    share = 0.0
    if steer != 0:
        side = _full_steer(actions, steer)
        share = min(1.0, abs(steer) / abs(actions[side, 0]))
        probs[side] += share
    probs[_straight(actions, gas)] += 1.0 - share
    return probs
