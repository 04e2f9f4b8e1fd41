"""The training-only episode wrappers: each changes where a training episode starts, when it ends or what it
pays, and none of them is on the env a3c.evaluate scores (make_env puts them in from the config's options)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np


class ReversedStart(gym.Wrapper):
    """For training only: with probability `share`, an episode begins mid-lap, the car facing back along road it
    is taken to have driven, as after a spin. The tiles up to a track point between half and seven eighths of the
    loop count as visited (drawn as touched road, without their reward), and the car stands on that point with its
    nose turned 180 degrees from the road's direction. The tiles left lie nearer behind it than ahead round the
    loop, so the episode teaches the turn back that a spin calls for and that no episode ended by SpinLimit
    reaches. Every step of such an episode has info["reversed_start"] = True: it is no lap, and the worker keeps
    its return out of the logged ones. Scoring never uses it: a3c.evaluate plays the stock episode."""

    def __init__(self, env: gym.Env, share: float):
        super().__init__(env)
        self.share, self.active = share, False

    def reset(self, **kwargs):
        from gymnasium.envs.box2d.car_dynamics import Car

        obs, info = self.env.reset(**kwargs)
        game = self.env.unwrapped
        self.active = bool(game.np_random.random() < self.share)
        if self.active:
            n = len(game.track)
            # Past half the loop: driving on the way it faces reaches the tiles left only after more than half
            # a lap of visited road, so turning back is the shorter way (from an earlier point the two are close).
            point = int(game.np_random.integers(n // 2, n * 7 // 8 + 1))
            for tile in game.road[: point + 1]:
                tile.road_visited = True
                tile.color[:] = game.road_color
            _, beta, x, y = game.track[point]
            game.car.destroy()
            game.car = Car(game.world, beta + math.pi, x, y)
            game.tile_visited_count = sum(tile.road_visited for tile in game.road)
            game.reward = game.prev_reward = 0.0  # no pay for the tiles the car stood on at the start
            obs = game.step(None)[0]  # as stock's reset does: one physics frame, the new car drawn
        info["reversed_start"] = self.active
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["reversed_start"] = self.active
        return obs, reward, terminated, truncated, info


class NoProgressLimit(gym.Wrapper):
    """For training only: truncates an episode once `frames` env frames pass without a tile visited for the first
    time, with info["stalled"] = True. A car that spun and turned round drives back over visited tiles for
    hundreds of frames, earning nothing; a truncation ends that, and the learner bootstraps from the critic
    there, as at the time limit. Scoring never uses it: a3c.evaluate plays the stock episode."""

    def __init__(self, env: gym.Env, frames: int):
        super().__init__(env)
        self.limit = frames

    def reset(self, **kwargs):
        self.tiles, self.since = 0, 0
        return super().reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        tiles = self.env.unwrapped.tile_visited_count
        if tiles > self.tiles:
            self.tiles, self.since = tiles, 0
        else:
            self.since += info.get("frames", 1)  # FastCarRacing's step is its whole action repeat
        if self.since >= self.limit and not (terminated or truncated):
            truncated, info["stalled"] = True, True
        return obs, reward, terminated, truncated, info


class SkipPenalty(gym.Wrapper):
    """For training only: a tile the car passes without touching costs `penalty` times a tile's reward (1000/N)
    on the step the car first touches a tile beyond it, and the charge is paid back if the car goes back for
    it. So a lap's shaped return is the raw one less `penalty` × the reward of the tiles still skipped at its
    end: the same order of laps as the raw reward, with a skip priced (1 + penalty) times, and charged on the
    step of the cut instead of as rewards that never come. Progress counts forwards round the loop only: a tile
    up to half the loop ahead of the furthest one reached moves it, so the loop's last tiles, which the car's
    rear can touch at the start, are behind. The reward EpisodeFrames logs underneath stays raw, and scoring
    never uses it: a3c.evaluate plays the stock episode."""

    def __init__(self, env: gym.Env, penalty: float):
        super().__init__(env)
        self.penalty = penalty

    def reset(self, **kwargs):
        out = super().reset(**kwargs)
        self.game = self.env.unwrapped
        n = len(self.game.road)
        self.furthest, self.seen, self.charged = 0, np.zeros(n, bool), np.zeros(n, bool)
        self.count = -1
        self.charge = self.penalty * 1000.0 / len(self.game.track)  # stock pays 1000/N a tile
        self._update()  # the tiles under the car before its first step
        return out

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        skipped, repaid = self._update()
        info["skipped_tiles"] = int(self.charged.sum())
        return obs, float(reward) - self.charge * (skipped - repaid), terminated, truncated, info

    def _update(self) -> tuple[int, int]:
        """(tiles charged, tiles paid back) by the first touches since the last call."""
        if self.game.tile_visited_count == self.count:  # stock counts every first touch: nothing new to read
            return 0, 0
        self.count = self.game.tile_visited_count
        visited = np.fromiter((t.road_visited for t in self.game.road), bool, len(self.game.road))
        new = np.flatnonzero(visited & ~self.seen)
        self.seen = visited
        repaid = int(self.charged[new].sum())
        self.charged[new] = False
        n, skipped = len(visited), 0
        ahead = [int(i) for i in new if 0 < (i - self.furthest) % n <= n // 2]
        if ahead:
            top = max(ahead, key=lambda i: (i - self.furthest) % n)
            between = (self.furthest + 1 + np.arange((top - self.furthest) % n - 1)) % n
            missed = between[~visited[between]]
            self.charged[missed], skipped = True, len(missed)
            self.furthest = top
        return skipped, repaid


class OffRoadPenalty(gym.Wrapper):
    """For training only: each env frame that ends with none of the car's four wheels on a road tile costs
    `penalty` reward. A spin starts where the car leaves the road: grass grips less than tarmac, so a car that
    runs wide at speed slides round, and --spin-frames then ends the episode only once it faces back. Charging
    the frames on the grass prices the running wide itself, on the step it happens, whether or not a spin
    follows. A cut corner is charged too, for the frames it spends off the road. FastCarRacing's step is its
    whole action repeat, so there the frames are charged by where the car is at the step's end. The reward
    EpisodeFrames logs underneath stays raw, and scoring never uses it: a3c.evaluate plays the stock episode."""

    def __init__(self, env: gym.Env, penalty: float):
        super().__init__(env)
        self.penalty = penalty

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        off = not any(wheel.tiles for wheel in self.env.unwrapped.car.wheels)
        info["off_road"] = off
        charge = self.penalty * info.get("frames", 1) if off else 0.0
        return obs, float(reward) - charge, terminated, truncated, info


def heading_error(car_angle: float, track_beta: float) -> float:
    """|angle| in [0, pi] between the car's nose and the track's direction at a track point.

    The two share one convention: stock places the car at the first track point with its angle set to that
    point's beta (the nose along (-sin beta, cos beta), the road's lateral direction being (cos beta, sin beta))."""
    d = (car_angle - track_beta) % (2 * math.pi)
    return min(d, 2 * math.pi - d)


def track_arrays(track) -> tuple[np.ndarray, np.ndarray]:
    """(points (n, 2), betas (n,)) of CarRacing's track, a list of (alpha, beta, x, y)."""
    return np.array([(x, y) for _, _, x, y in track]), np.array([beta for _, beta, _, _ in track])


def facing_back(hull, points: np.ndarray, betas: np.ndarray) -> tuple[int, bool]:
    """(the track point nearest the car, whether its nose points more than 90 degrees away from the road there)."""
    x, y = hull.position
    nearest = int(np.argmin(np.hypot(points[:, 0] - x, points[:, 1] - y)))
    return nearest, heading_error(hull.angle, betas[nearest]) > math.pi / 2


class SpinLimit(gym.Wrapper):
    """For training only: terminates an episode once the car has faced more than 90 degrees away from the road's
    direction (at its nearest track point) for `frames` env frames in a row, with info["spun"] = True.

    A spin in a hairpin costs the raw reward little at the time; what it costs is what follows, tiles skipped
    and, once the car rejoins the road facing the other way, hundreds of frames driven back over visited road
    that a frame tells from the right way only by stock's faint stripe on untouched tiles (--road-contrast).
    Ending the episode there makes the learner pay for the spin itself: no bootstrap, so the rest of the lap's
    value is lost where the car came in too fast. A car that a ReversedStart left facing back is not counted
    until it has first faced the road's way. Scoring never uses it: a3c.evaluate plays the stock episode.

    drive_on (--after-spin drive-on): the step is not terminated but marked info["cut"] = True, which the
    worker takes as the end of the return (no bootstrap, as at a termination) while the car drives on from
    where it stands, its memory kept. An ended episode never trains what comes after a spin, so the policy has
    never been taught the turn back that a test episode needs there; this trains it after real spins. After a
    cut the count waits, as after a ReversedStart, until the car has faced the road's way again."""

    def __init__(self, env: gym.Env, frames: int, drive_on: bool = False):
        super().__init__(env)
        self.limit, self.drive_on = frames, drive_on

    def reset(self, **kwargs):
        out = super().reset(**kwargs)
        self.game = self.env.unwrapped
        self.points, self.betas = track_arrays(self.game.track)
        self.backwards, self.waiting = 0, None  # None: the first step's info says whether the start is reversed
        return out

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        back = facing_back(self.game.car.hull, self.points, self.betas)[1]
        if self.waiting is None:
            self.waiting = bool(info.get("reversed_start"))
        self.waiting = self.waiting and back  # it waits until the car has faced the road's way
        if back and not self.waiting:
            self.backwards += info.get("frames", 1)  # FastCarRacing's step is its whole action repeat
        else:
            self.backwards = 0
        if self.backwards >= self.limit and not (terminated or truncated):
            info["spun"] = True
            if self.drive_on:
                info["cut"], self.backwards, self.waiting = True, 0, True
            else:
                terminated = True
        return obs, reward, terminated, truncated, info
