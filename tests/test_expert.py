"""a3c.expert: it drives a whole lap from the game's state, and maps its command onto discrete actions."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import envs
from a3c.expert import Expert, Settings, soft_label
from envs.car_racing import FastCarRacing
from tests.conftest import ROOT


def undrawn_env() -> FastCarRacing:
    """Physics and reward only: the expert never looks at the pixels, and the reward never depends on them."""
    env = FastCarRacing()
    blank = np.zeros((96, 96, 3), dtype=np.uint8)
    env._render = lambda mode: blank
    return env


def drive(seed: int, settings: Settings | None = None) -> tuple[float, int, bool]:
    env, expert = undrawn_env(), Expert(settings or Settings())
    env.reset(seed=seed)
    expert.reset(env)
    total = 0.0
    for frame in range(1, 1001):
        _, reward, terminated, truncated, _ = env.step(expert.command())
        total += reward
        if terminated or truncated:
            break
    return total, frame, env.unwrapped.tile_visited_count == len(env.unwrapped.track)


@pytest.mark.parametrize("seed", [3, 4])
def test_it_visits_every_tile_within_the_time_limit(seed):
    """A lap of every tile in n frames scores 1000 - 0.1 n: more than 900 only if it ends before frame 1000."""
    total, frames, lap = drive(seed)
    assert lap and frames < 1000
    assert total == pytest.approx(1000 - 0.1 * frames, abs=0.5)


def test_without_traction_control_or_braking_it_loses_the_road():
    """The settings matter: with grip assumed unlimited it takes corners too fast and the lap fails."""
    assert not drive(3, Settings(lateral_accel=1e6, braking=1e6, wheel_slip=1e6))[2]


def test_its_command_maps_onto_the_nearest_discrete_action(monkeypatch):
    actions = envs.ACTION_SETS["default"]  # accelerate, brake, left, right
    # from a fresh start: a steer of half or more is a full one whatever the gas; any brake is the brake; a
    # smaller steer waits (the nearest of the set to (0, gas) goes, the first on a tie)
    cases = {(0.8, 0.0, 0.0): 3, (-0.8, 1.0, 0.0): 2, (0.1, 1.0, 0.0): 0, (0.3, 0.0, 0.8): 1, (0.2, 0.0, 0.0): 0}
    for command, index in cases.items():
        expert = Expert()
        monkeypatch.setattr(expert, "command", lambda c=command: np.array(c, dtype=np.float32))
        assert expert.discrete(actions) == index, command


def test_a_partial_steer_is_dithered_into_full_ones(monkeypatch):
    """A steer of 0.3 every step: the running sum goes 0.3 (wait), 0.6 (right, -0.4), -0.1, 0.2, 0.5 (right,
    -0.5), -0.2: two full rights in six steps, 0.33 of a steer on average."""
    expert = Expert()
    monkeypatch.setattr(expert, "command", lambda: np.array([0.3, 1.0, 0.0], dtype=np.float32))
    chosen = [expert.discrete(envs.ACTION_SETS["default"]) for _ in range(6)]
    assert chosen == [0, 3, 0, 0, 3, 0]
    assert expert.steer_sum == pytest.approx(-0.2)


def test_a_soft_label_gives_the_dithering_s_frequencies():
    """soft_label by hand, and against discrete()'s sigma-delta: a steer of 0.3 for ten steps gives the sums
    0.3, 0.6 (right), -0.1, 0.2, 0.5 (right), -0.2, 0.1, 0.4, 0.7 (right), 0.0: three rights in ten, the 0.3 of
    right that soft_label gives at once."""
    default, stock5 = envs.ACTION_SETS["default"], envs.ACTION_SETS["stock5"]  # stock5 steers at most 0.6
    cases = [
        ((0.3, 1.0, 0.0), default, [0.7, 0.0, 0.0, 0.3]),
        ((-0.8, 0.6, 0.0), default, [0.2, 0.0, 0.8, 0.0]),
        ((0.3, 0.0, 0.8), default, [0.0, 1.0, 0.0, 0.0]),  # any brake is the brake
        ((0.0, 1.0, 0.0), default, [1.0, 0.0, 0.0, 0.0]),
        ((0.3, 0.2, 0.0), stock5, [0.0, 0.0, 0.5, 0.5, 0.0]),  # half of stock5's right, half its gas of 0.2
        ((-0.9, 0.0, 0.0), stock5, [0.0, 1.0, 0.0, 0.0, 0.0]),  # more than it can steer: all left
    ]
    for command, actions, expected in cases:
        assert soft_label(np.array(command), actions).tolist() == pytest.approx(expected), command
    expert, command = Expert(), np.array([0.3, 1.0, 0.0], dtype=np.float32)
    chosen = [expert.discrete(default, command) for _ in range(10)]
    assert np.bincount(chosen, minlength=4).tolist() == [7, 0, 0, 3]


def evaluate(*args):
    cmd = [sys.executable, "-m", "a3c.evaluate", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)


def test_evaluate_scores_the_expert_on_the_protocol(tmp_path):
    out = tmp_path / "expert.json"
    result = evaluate("--expert", "--episodes", "1", "--seed", "3", "--fast", "--json", str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    score = json.loads(out.read_text())
    assert score["policy"] == "expert continuous" and score["env_id"] == "FastCarRacing-v0"
    assert score["returns"] == [pytest.approx(drive(3)[0], abs=1e-6)]  # the same drive, drawn or not


@pytest.mark.parametrize(
    "args, message",
    [
        (["runs/reference/model.pt", "--expert"], "not both"),
        ([], "a checkpoint is needed"),
        (["--expert", "--random"], "--expert drives by itself"),
    ],
)
def test_evaluate_refuses_an_expert_with_a_checkpoint_or_a_policy_option(args, message):
    result = evaluate(*args)
    assert result.returncode == 2 and message in result.stderr and "Traceback" not in result.stderr
