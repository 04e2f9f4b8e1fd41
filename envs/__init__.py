"""CarRacing as the agent sees it: gymnasium's env plus the agent's observation and action wrappers.

Wrapper order matters. RecordEpisodeStatistics sits directly on the stock env, so episode returns and lengths
are the raw reward and raw frames whatever wraps it. Grayscale and stacking come after the action repeat, so
only the frame the agent sees is converted.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import (
    FrameStackObservation,
    GrayscaleObservation,
    RecordEpisodeStatistics,
    RecordVideo,
    RepeatAction,
)

# (steer, gas, brake) for each discrete action.
ACTION_SETS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "default": ((0.0, 1.0, 0.0), (0.0, 0.0, 0.8), (-1.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    # gymnasium's own continuous=False mapping: nothing, left, right, gas, brake
    "stock5": ((0.0, 0.0, 0.0), (-0.6, 0.0, 0.0), (0.6, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 0.8)),
}


class DiscreteActions(gym.ActionWrapper):
    """Maps an action index to one of a fixed list of continuous (steer, gas, brake) actions."""

    def __init__(self, env: gym.Env, actions):
        super().__init__(env)
        self.actions = np.asarray(actions, dtype=np.float64)  # the stock env steps in float64
        self.action_space = gym.spaces.Discrete(len(self.actions))

    def action(self, action):
        return self.actions[int(action)]


def make_env(
    env_id: str = "CarRacing-v3",
    action_set: str = "default",
    action_repeat: int = 4,
    frame_stack: int = 4,
    render_mode: str | None = None,
    video_dir: str | None = None,
    video_episodes: int = 3,
) -> Callable[[], gym.Env]:
    """A thunk that builds the wrapped env, so each rank builds its own after MPI has started."""

    def thunk() -> gym.Env:
        env = gym.make(env_id, continuous=True, render_mode="rgb_array" if video_dir else render_mode)
        if video_dir:
            env = RecordVideo(env, video_dir, episode_trigger=lambda ep: ep < video_episodes, disable_logger=True)
        env = RecordEpisodeStatistics(env)
        env = DiscreteActions(env, ACTION_SETS[action_set])
        if action_repeat > 1:
            env = RepeatAction(env, action_repeat)
        env = GrayscaleObservation(env, keep_dim=False)
        env = FrameStackObservation(env, frame_stack)
        return env

    return thunk


def make_env_from_config(cfg, **kwargs) -> Callable[[], gym.Env]:
    return make_env(cfg.env_id, cfg.action_set, cfg.action_repeat, cfg.frame_stack, **kwargs)


def spaces(cfg) -> tuple[tuple[int, ...], int]:
    """(observation shape, number of actions) of the wrapped env, without resetting it."""
    env = make_env_from_config(cfg)()
    try:
        return env.observation_space.shape, int(env.action_space.n)
    finally:
        env.close()
