"""CarRacing as the agent sees it: the env plus the agent's observation and action wrappers.

Two envs give the same game. `CarRacing-v3` is gymnasium's stock env; `FastCarRacing-v0` (envs/car_racing.py)
is pixel-identical to it and holds the action repeat inside, so skipped frames are simulated but not drawn.

Wrapper order matters. `EpisodeFrames` sits under every wrapper that changes the reward, so episode returns
are the raw reward and lengths are frames, whatever wraps it. Grayscale and stacking come after the action repeat, so only the frame
the agent sees is converted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FrameStackObservation, GrayscaleObservation, RecordVideo, RepeatAction

STOCK_ID = "CarRacing-v3"
FAST_ID = "FastCarRacing-v0"

# Frame-level time limit, exact for every action repeat; the same 1000 frames as CarRacing-v3's TimeLimit.
gym.register(FAST_ID, entry_point="envs.car_racing:FastCarRacing", kwargs={"max_episode_frames": 1000})

# (steer, gas, brake) for each discrete action.
ACTION_SETS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "default": ((0.0, 1.0, 0.0), (0.0, 0.0, 0.8), (-1.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    # gymnasium's own continuous=False mapping: nothing, left, right, gas, brake
    "stock5": ((0.0, 0.0, 0.0), (-0.6, 0.0, 0.0), (0.6, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 0.8)),
    # the default's four, then ways to hold or shed speed short of the full brake: coast, half gas, a soft brake
    "graded": (
        (0.0, 1.0, 0.0),
        (0.0, 0.0, 0.8),
        (-1.0, 0.0, 0.0),
        (1.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.5, 0.0),
        (0.0, 0.0, 0.3),
    ),
}


class DiscreteActions(gym.ActionWrapper):
    """Maps an action index to one of a fixed list of continuous (steer, gas, brake) actions."""

    def __init__(self, env: gym.Env, actions):
        super().__init__(env)
        self.actions = np.asarray(actions, dtype=np.float64)  # the stock env steps in float64
        self.action_space = gym.spaces.Discrete(len(self.actions))

    def action(self, action):
        return self.actions[int(action)]


class UnitBoxActions(gym.ActionWrapper):
    """Actions in [0, 1]^3, as a Beta policy gives them, onto CarRacing's (steer in [-1, 1], gas, brake)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.action_space = gym.spaces.Box(0.0, 1.0, action_shape("beta"), np.float32)

    def action(self, action):
        u = np.clip(np.asarray(action, dtype=np.float64), 0.0, 1.0)  # the stock env steps in float64
        return np.array([2.0 * u[0] - 1.0, u[1], u[2]])


class Grayscale(GrayscaleObservation):
    """gymnasium's GrayscaleObservation (keep_dim=False), bit for bit, three times as fast.

    gymnasium multiplies every channel of every pixel by its float64 weight and sums along the colour axis.
    Each product depends only on a uint8, so here the products come from three 256-entry tables and are added
    in numpy's order (red, then green, then blue): the same float64 operations on the same values, without
    a multiply per pixel or a reduction along a 3-long axis.
    """

    WEIGHTS = (0.2125, 0.7154, 0.0721)  # gymnasium's red, green and blue weights

    def __init__(self, env: gym.Env):
        super().__init__(env, keep_dim=False)
        red, green, blue = (np.arange(256, dtype=np.float64) * w for w in self.WEIGHTS)

        def gray(obs: np.ndarray) -> np.ndarray:
            total = np.take(red, obs[..., 0])
            total += np.take(green, obs[..., 1])
            total += np.take(blue, obs[..., 2])
            return total.astype(np.uint8)

        self.func = gray


ROAD_LEVELS = (96, 112)  # [lo, hi): the gray levels of the stock road, its unvisited tiles' stripes and its edges


def contrast_table(factor: float, band: tuple[int, int] = ROAD_LEVELS) -> np.ndarray:
    """The 256-entry uint8 table RoadContrast applies: piecewise linear and nondecreasing, through (0, 0) and
    (256, 256), its slope `factor` across the band and the same slope below 1 on both sides of it."""
    lo, hi = band
    inside = factor * (hi - lo)
    squeeze = (256 - inside) / (256 - (hi - lo))
    knots_x, knots_y = [0, lo, hi, 256], [0, lo * squeeze, lo * squeeze + inside, 256]
    return np.floor(np.interp(np.arange(256) + 0.5, knots_x, knots_y)).clip(0, 255).astype(np.uint8)


class RoadContrast(gym.ObservationWrapper):
    """Spreads the gray levels of the stock road `factor` times wider (config.Config.road_contrast says why)."""

    def __init__(self, env: gym.Env, factor: float):
        super().__init__(env)
        self.table = contrast_table(factor)

    def observation(self, obs: np.ndarray) -> np.ndarray:
        return np.take(self.table, obs)


class ReversedStart(gym.Wrapper):
    """For training only: with probability `share`, an episode begins mid-lap, the car facing back along road it
    is taken to have driven, as after a spin. The tiles up to a track point between an eighth and half of the loop
    count as visited (drawn as touched road, without their reward), and the car stands on that point with its
    nose turned 180 degrees from the road's direction. Its only reward lies behind it, so the episode teaches
    the turn back that a spin calls for and that no episode ended by SpinLimit ever reaches. Every step of such
    an episode has info["reversed_start"] = True: it is no lap, and the worker keeps its return out of the
    logged ones. Scoring never uses it: a3c.evaluate plays the stock episode."""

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
            point = int(game.np_random.integers(n // 8, n // 2 + 1))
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
    that no frame on screen tells from the right way. Ending the episode there makes the learner pay for the
    spin itself: no bootstrap, so the rest of the lap's value is lost where the car came in too fast. A car that
    a ReversedStart left facing back is not counted until it has first faced the road's way. Scoring never uses
    it: a3c.evaluate plays the stock episode."""

    def __init__(self, env: gym.Env, frames: int):
        super().__init__(env)
        self.limit = frames

    def reset(self, **kwargs):
        out = super().reset(**kwargs)
        self.game = self.env.unwrapped
        self.points, self.betas = track_arrays(self.game.track)
        self.backwards, self.turned = 0, False
        return out

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        back = facing_back(self.game.car.hull, self.points, self.betas)[1]
        self.turned = self.turned or not back
        # A ReversedStart's car starts facing back: its count begins once it has turned to face the road's way.
        if back and (self.turned or not info.get("reversed_start")):
            self.backwards += info.get("frames", 1)  # FastCarRacing's step is its whole action repeat
        else:
            self.backwards = 0
        if self.backwards >= self.limit and not (terminated or truncated):
            terminated, info["spun"] = True, True
        return obs, reward, terminated, truncated, info


class EpisodeFrames(gym.Wrapper):
    """At an episode's end, info["episode"] = {"r": raw return, "l": frames, "t": seconds}.

    Like gymnasium's RecordEpisodeStatistics, but it counts `info["frames"]` frames for a step that reports
    them (FastCarRacing with its repeat inside), so "l" is frames on both envs.
    """

    def reset(self, **kwargs):
        self.episode_return, self.episode_frames, self.start = 0.0, 0, time.perf_counter()
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.episode_return += float(reward)
        self.episode_frames += int(info.get("frames", 1))
        if terminated or truncated:
            info["episode"] = {
                "r": self.episode_return,
                "l": self.episode_frames,
                "t": round(time.perf_counter() - self.start, 6),
            }
        return obs, reward, terminated, truncated, info


def make_env(
    env_id: str = FAST_ID,
    action_set: str = "default",
    action_repeat: int = 4,
    frame_stack: int = 4,
    render_mode: str | None = None,
    video_dir: str | None = None,
    video_episodes: int = 3,
    policy: str = "categorical",
    domain_randomize: bool = False,
    stall_frames: int = 0,
    spin_frames: int = 0,
    skip_penalty: float = 0.0,
    road_contrast: float = 1.0,
    reverse_starts: float = 0.0,
) -> Callable[[], gym.Env]:
    """A thunk that builds the wrapped env, so each rank builds its own after MPI has started. policy "beta"
    takes continuous actions in [0, 1]^3 instead of action_set's discrete ones, and "continuous" CarRacing's
    own (steer, gas, brake), as a3c.expert drives. domain_randomize: CarRacing's random colours, drawn anew at
    every reset. stall_frames: NoProgressLimit's frames, spin_frames: SpinLimit's, skip_penalty: SkipPenalty's
    (0: none); road_contrast: RoadContrast's factor (1: none); reverse_starts: ReversedStart's share (0: none)."""

    def thunk() -> gym.Env:
        render = "rgb_array" if video_dir else render_mode
        fast = env_id == FAST_ID
        kwargs = {"action_repeat": action_repeat} if fast else {}
        env = gym.make(env_id, continuous=True, render_mode=render, domain_randomize=domain_randomize, **kwargs)
        if video_dir:
            env = RecordVideo(env, video_dir, episode_trigger=lambda ep: ep < video_episodes, disable_logger=True)
        if reverse_starts:  # first: every wrapper above resets on the moved car and the visited tiles
            env = ReversedStart(env, reverse_starts)
        if stall_frames:
            env = NoProgressLimit(env, stall_frames)
        if spin_frames:
            env = SpinLimit(env, spin_frames)
        env = EpisodeFrames(env)
        if skip_penalty:  # outside EpisodeFrames, which logs the raw reward
            env = SkipPenalty(env, skip_penalty)
        if policy == "beta":
            env = UnitBoxActions(env)
        elif policy != "continuous":
            env = DiscreteActions(env, ACTION_SETS[action_set])
        if action_repeat > 1 and not fast:
            env = RepeatAction(env, action_repeat)
        env = Grayscale(env)
        if road_contrast != 1:
            env = RoadContrast(env, road_contrast)
        env = FrameStackObservation(env, frame_stack)
        return env

    return thunk


def make_env_from_config(cfg, **kwargs) -> Callable[[], gym.Env]:
    kwargs.setdefault("policy", getattr(cfg, "policy", "categorical"))
    kwargs.setdefault("domain_randomize", getattr(cfg, "colors", "stock") == "random")
    kwargs.setdefault("stall_frames", getattr(cfg, "stall_frames", 0))
    kwargs.setdefault("spin_frames", getattr(cfg, "spin_frames", 0))
    kwargs.setdefault("skip_penalty", getattr(cfg, "skip_penalty", 0.0))
    kwargs.setdefault("road_contrast", getattr(cfg, "road_contrast", 1.0))
    kwargs.setdefault("reverse_starts", getattr(cfg, "reverse_starts", 0.0))
    return make_env(cfg.env_id, cfg.action_set, cfg.action_repeat, cfg.frame_stack, **kwargs)


def action_count(space: gym.Space) -> int:
    """The number of discrete actions, or of a continuous action's dimensions."""
    return int(space.n if isinstance(space, gym.spaces.Discrete) else space.shape[0])


def action_shape(policy: str) -> tuple[int, ...]:
    """One action's shape as a worker stores it: () for a categorical policy's index, (3,) for a Beta policy's
    (steer, gas, brake). Memory is sized from this before any env exists."""
    return (3,) if policy == "beta" else ()


def spaces(cfg) -> tuple[tuple[int, ...], int]:
    """(observation shape, number of discrete actions or of action dimensions) of the wrapped env, without
    resetting it."""
    env = make_env_from_config(cfg)()
    try:
        return env.observation_space.shape, action_count(env.action_space)
    finally:
        env.close()
