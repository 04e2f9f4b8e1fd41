"""CarRacing as the agent sees it: the env plus the agent's observation and action wrappers.

Two envs give the same game. `CarRacing-v3` is gymnasium's stock env; `FastCarRacing-v0` (envs/car_racing.py)
is pixel-identical to it and holds the action repeat inside, so skipped frames are simulated but not drawn.

Wrapper order matters. `EpisodeFrames` sits under every wrapper that changes the reward, so episode returns
are the raw reward and lengths are frames, whatever wraps it. Grayscale and stacking come after the action repeat, so only the frame
the agent sees is converted.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FrameStackObservation, GrayscaleObservation, RecordVideo, RepeatAction

from envs.training import (  # noqa: F401 (envs.facing_back and the rest are read from here too)
    NoProgressLimit,
    OffRoadPenalty,
    ReversedStart,
    SkipPenalty,
    SpinLimit,
    facing_back,
    heading_error,
    track_arrays,
)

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
    offroad_penalty: float = 0.0,
    after_spin: str = "end",
) -> Callable[[], gym.Env]:
    """A thunk that builds the wrapped env, so each rank builds its own after MPI has started. policy "beta"
    takes continuous actions in [0, 1]^3 instead of action_set's discrete ones, and "continuous" CarRacing's
    own (steer, gas, brake), as a3c.expert drives. domain_randomize: CarRacing's random colours, drawn anew at
    every reset. stall_frames: NoProgressLimit's frames, spin_frames: SpinLimit's, skip_penalty: SkipPenalty's
    (0: none); road_contrast: RoadContrast's factor (1: none); reverse_starts: ReversedStart's share (0: none);
    offroad_penalty: OffRoadPenalty's reward a frame (0: none); after_spin "drive-on": SpinLimit cuts, not ends."""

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
            env = SpinLimit(env, spin_frames, drive_on=after_spin == "drive-on")
        env = EpisodeFrames(env)
        if skip_penalty:  # outside EpisodeFrames, which logs the raw reward
            env = SkipPenalty(env, skip_penalty)
        if offroad_penalty:  # outside EpisodeFrames too
            env = OffRoadPenalty(env, offroad_penalty)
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
    kwargs.setdefault("offroad_penalty", getattr(cfg, "offroad_penalty", 0.0))
    kwargs.setdefault("after_spin", getattr(cfg, "after_spin", "end"))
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
