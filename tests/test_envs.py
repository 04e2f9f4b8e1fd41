"""The agent's view of CarRacing: wrappers keep the raw reward, and evaluation sees only the stock env."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.box2d.car_racing import CarRacing

import envs
from a3c.config import Config
from a3c.evaluate import make_eval_env


def test_discrete_actions_map_to_the_default_set():
    env = envs.DiscreteActions(gym.make("CarRacing-v3"), envs.ACTION_SETS["default"])
    assert env.action_space == gym.spaces.Discrete(4)
    np.testing.assert_array_equal(env.action(0), [0, 1, 0])  # accelerate
    np.testing.assert_array_equal(env.action(1), [0, 0, 0.8])  # brake
    np.testing.assert_array_equal(env.action(2), [-1, 0, 0])  # left
    np.testing.assert_array_equal(env.action(3), [1, 0, 0])  # right


def test_the_graded_set_adds_coasting_half_gas_and_a_soft_brake_to_the_default():
    graded = envs.ACTION_SETS["graded"]
    assert graded[:4] == envs.ACTION_SETS["default"]  # a policy's first four logits mean what they meant
    assert graded[4:] == ((0, 0, 0), (0, 0.5, 0), (0, 0, 0.3))
    env = envs.make_env(envs.STOCK_ID, action_repeat=1, action_set="graded")()
    assert env.action_space == gym.spaces.Discrete(7)
    # After 100 frames of full gas down the first straight, 40 frames of each: the full brake sheds the most
    # speed, then the soft brake, then coasting (its wheels still spin down), then half gas, then full gas.
    speeds = {}
    for a in (0, 1, 4, 5, 6):
        env.reset(seed=2)
        for _ in range(100):
            env.step(0)
        v0 = np.hypot(*env.unwrapped.car.hull.linearVelocity)
        for _ in range(40):
            env.step(a)
        speeds[a] = np.hypot(*env.unwrapped.car.hull.linearVelocity) - v0
    assert speeds[1] < speeds[6] < 0 < speeds[4] < speeds[5] < speeds[0], speeds


def test_wrapped_env_sums_raw_rewards_of_the_stock_env():
    # 60 agent steps at action repeat 4 are 240 stock frames with the same action held.
    wrapped = envs.make_env(envs.STOCK_ID, action_repeat=4, frame_stack=4)()
    stock = gym.make("CarRacing-v3")
    obs, _ = wrapped.reset(seed=3)
    stock.reset(seed=3)
    assert obs.shape == (4, 96, 96) and obs.dtype == np.uint8
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = int(rng.integers(4))
        obs, reward, *_ = wrapped.step(a)
        expected = sum(stock.step(np.array(envs.ACTION_SETS["default"][a]))[1] for _ in range(4))
        assert reward == np.float64(expected)
    frame = stock.unwrapped.state  # the last stock RGB frame
    gray = np.sum(np.multiply(frame, [0.2125, 0.7154, 0.0721]), axis=-1).astype(np.uint8)
    np.testing.assert_array_equal(obs[-1], gray)  # newest frame last in the stack


def test_episode_statistics_are_raw_frames_and_reward():
    env = envs.make_env(envs.STOCK_ID, action_repeat=8)()
    env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        _, r, terminated, truncated, info = env.step(0)
        total, steps = total + r, steps + 1
        if terminated or truncated:
            break
    assert info["episode"]["l"] == 1000 and steps == 125  # the stock time limit, in frames
    assert info["episode"]["r"] == np.float64(total)


def test_evaluation_env_is_stock_carracing_with_no_reward_wrappers():
    cfg = Config(env_id="FastCarRacing-v0", reward_scale=0.001, action_repeat=2)
    env = make_eval_env(cfg)
    assert type(env.unwrapped) is CarRacing and env.unwrapped.spec.id == "CarRacing-v3"
    layer = env
    while layer is not env.unwrapped:
        assert not isinstance(layer, gym.RewardWrapper), f"{type(layer).__name__} changes the reward"
        assert type(layer).__name__ in {
            "FrameStackObservation",
            "Grayscale",
            "RoadContrast",
            "RepeatAction",
            "DiscreteActions",
            "EpisodeFrames",
            "TimeLimit",
            "OrderEnforcing",
            "PassiveEnvChecker",
        }, type(layer).__name__
        layer = layer.env


def test_fast_and_stock_evaluation_give_the_same_returns():
    import torch

    from a3c.evaluate import actor, run_episode
    from a3c.model import ActorCritic

    torch.manual_seed(0)
    model = ActorCritic((4, 96, 96), 4)
    cfg = Config(action_repeat=4)
    for policy, seed in (("greedy", 1_000_000), ("sample", 1_000_001)):
        stock_env, fast_env = make_eval_env(cfg), make_eval_env(cfg, fast=True)
        stock = run_episode(stock_env, actor(model, policy, stock_env), seed)
        fast = run_episode(fast_env, actor(model, policy, fast_env), seed)
        assert stock == fast, (policy, stock, fast)


def test_training_env_defaults_to_fast_with_repeat_inside():
    from envs.car_racing import FastCarRacing

    env = envs.make_env_from_config(Config(action_repeat=4))()
    assert isinstance(env.unwrapped, FastCarRacing) and env.unwrapped.action_repeat == 4
    layer = env
    while layer is not env.unwrapped:
        assert not isinstance(layer, gym.wrappers.RepeatAction), "the repeat must not be applied twice"
        layer = layer.env


def test_grayscale_is_gymnasiums_for_every_colour():
    from gymnasium.wrappers import GrayscaleObservation

    base = gym.make(envs.STOCK_ID)
    ours, theirs = envs.Grayscale(base), GrayscaleObservation(base, keep_dim=False)
    assert ours.observation_space == theirs.observation_space
    green_blue = np.stack(np.meshgrid(np.arange(256), np.arange(256), indexing="ij"), -1).astype(np.uint8)
    for red in range(256):  # all 2^24 colours, one red level at a time
        image = np.concatenate([np.full((256, 256, 1), red, np.uint8), green_blue], -1)
        assert np.array_equal(ours.observation(image), theirs.observation(image)), f"red {red}"
    # and on an image whose channels are not contiguous, as CarRacing's transposed frames are
    frame = np.random.default_rng(0).integers(0, 256, (3, 96, 96), dtype=np.uint8).transpose(2, 1, 0)
    assert np.array_equal(ours.observation(frame), theirs.observation(frame))
    base.close()


def test_random_colors_draw_new_colours_every_training_episode_and_evaluation_keeps_stocks():
    cfg = Config(colors="random")
    env = envs.make_env_from_config(cfg)()
    looks = []
    for seed in (1, 2):
        env.reset(seed=seed)
        looks.append((tuple(env.unwrapped.grass_color), tuple(env.unwrapped.road_color)))
    assert env.unwrapped.domain_randomize and looks[0] != looks[1]
    stock = envs.make_env_from_config(Config())()
    stock.reset(seed=1)
    assert tuple(stock.unwrapped.grass_color) == (102, 230, 102)  # gymnasium's fixed green
    assert not make_eval_env(cfg).unwrapped.domain_randomize


def wrappers(env) -> list[str]:
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    return names


def assert_training_only(cfg, name):
    """A shaping wrapper must be in cfg's training env, not in the default's, and in neither evaluation env."""
    assert name in wrappers(envs.make_env_from_config(cfg)())
    assert name not in wrappers(envs.make_env_from_config(Config())())
    assert name not in wrappers(make_eval_env(cfg)) and name not in wrappers(make_eval_env(cfg, fast=True))


def test_a_car_that_faces_backwards_for_spin_frames_ends_its_episode_in_training_only():
    cfg = Config(spin_frames=12)  # at the default repeat 4: 3 agent steps
    env = envs.make_env_from_config(cfg)()
    env.reset(seed=4)
    game = env.unwrapped
    points = np.array([(x, y) for _, _, x, y in game.track])
    directions = np.array([(-np.sin(beta), np.cos(beta)) for _, beta, _, _ in game.track])  # the way the loop runs
    gas, left = envs.ACTION_SETS["default"].index((0.0, 1.0, 0.0)), envs.ACTION_SETS["default"].index((-1.0, 0.0, 0.0))
    backwards, steps = 0, 0
    while True:  # up to speed down the first straight, then full left lock until the car has turned round
        _, _, terminated, truncated, info = env.step(gas if steps < 12 else left)
        steps += 1
        hull = game.car.hull
        nearest = np.argmin(np.hypot(*(points - np.array(hull.position)).T))
        nose = np.array([-np.sin(hull.angle), np.cos(hull.angle)])
        backwards = backwards + 1 if nose @ directions[nearest] < 0 else 0  # more than 90 degrees off the road
        assert terminated == (backwards == 3), (steps, backwards)
        if terminated or truncated:
            break
    assert info["spun"] and not truncated and 14 <= steps <= 40
    env.reset(seed=4)
    for _ in range(22):  # straight down the first straight: never backwards
        *_, terminated, _, info = env.step(gas)
        assert not terminated and "spun" not in info
    assert_training_only(cfg, "SpinLimit")


def test_after_spin_drive_on_cuts_the_return_at_a_spin_and_counts_again_once_the_car_has_faced_the_road():
    env = envs.make_env_from_config(Config(spin_frames=12, after_spin="drive-on"))()
    env.reset(seed=4)
    game = env.unwrapped
    points = np.array([(x, y) for _, _, x, y in game.track])
    directions = np.array([(-np.sin(beta), np.cos(beta)) for _, beta, _, _ in game.track])  # the way the loop runs
    gas, left = envs.ACTION_SETS["default"].index((0.0, 1.0, 0.0)), envs.ACTION_SETS["default"].index((-1.0, 0.0, 0.0))
    backwards, waiting, cuts = 0, False, []
    for step in range(1, 161):  # up to speed, then circling on full left lock with a touch of gas every other step
        _, _, terminated, truncated, info = env.step(gas if step <= 12 or step % 2 else left)
        hull = game.car.hull
        nearest = np.argmin(np.hypot(*(points - np.array(hull.position)).T))
        back = np.array([-np.sin(hull.angle), np.cos(hull.angle)]) @ directions[nearest] < 0
        waiting = waiting and back  # after a cut: until the nose has been within 90 degrees of the road's way
        backwards = backwards + 1 if back and not waiting else 0
        assert not (terminated or truncated), step  # the episode drives on
        assert info.get("cut", False) == (backwards == 3) == info.get("spun", False), (step, backwards, waiting)
        if backwards == 3:
            cuts.append(step)
            backwards, waiting = 0, True
    assert len(cuts) >= 2, cuts  # it spun, faced the road's way again, and spun again


def test_a_car_that_finds_no_new_tile_for_stall_frames_is_truncated_in_training_only():
    cfg = Config(stall_frames=100)  # at the default repeat 4: 25 agent steps
    env = envs.make_env_from_config(cfg)()
    env.reset(seed=4)
    brake, tiles, since, frames = envs.ACTION_SETS["default"].index((0.0, 0.0, 0.8)), 0, 0, 0
    while True:  # braked at a standstill: the tiles under the car at the start, then no other
        _, _, terminated, truncated, info = env.step(brake)
        frames += 4
        since = 0 if env.unwrapped.tile_visited_count > tiles else since + 4
        tiles = env.unwrapped.tile_visited_count
        assert truncated == (since == 100), (frames, since)
        if terminated or truncated:
            break
    assert not terminated and info["stalled"] and info["episode"]["l"] == frames and 1 <= tiles <= 3
    # Full gas down the first straight finds a new tile every few frames (and leaves the road after 88 frames).
    env.reset(seed=4)
    for _ in range(22):
        *_, truncated, info = env.step(0)
        assert not truncated and "stalled" not in info
    assert env.unwrapped.tile_visited_count >= 20
    assert_training_only(cfg, "NoProgressLimit")


class _Tiles(gym.Env):
    """A loop of 10 tiles that each step touches the tiles it is told to, paying stock's 1000/N for a first touch."""

    observation_space = gym.spaces.Discrete(1)
    action_space = gym.spaces.Discrete(1)

    def __init__(self):
        self.track = [None] * 10

    def reset(self, seed=None, options=None):
        self.road = [type("Tile", (), {"road_visited": False})() for _ in self.track]
        self.tile_visited_count = 0
        return 0, {}

    def mark(self, *tiles):
        """Touches tiles the way stock's contact listener does: visited, and counted once."""
        for i in tiles:
            self.tile_visited_count += not self.road[i].road_visited
            self.road[i].road_visited = True

    def step(self, touched):
        reward = 0.0
        for i in touched:
            reward += 0.0 if self.road[i].road_visited else 100.0
            self.mark(i)
        return 0, reward, False, False, {}


def test_a_skipped_tile_costs_its_reward_at_the_cut_and_is_paid_back_when_the_car_goes_back_for_it():
    env = envs.SkipPenalty(_Tiles(), penalty=0.5)  # 0.5 x 100 = 50 a skipped tile
    env.reset()
    env.unwrapped.mark(0, 9)  # the start: the car on tile 0, its rear on the loop's last tile, which is behind it
    env._update()  # as reset sees the tiles its own first world step touched
    # (tiles touched this step, raw reward, shaped reward, tiles charged and not yet paid back)
    steps = [
        ([1], 100, 100, 0),  # the next tile
        ([4], 100, 100 - 2 * 50, 2),  # a cut past 2 and 3
        ([3], 100, 100 + 50, 1),  # back for 3
        ([5, 6, 8], 300, 300 - 50, 2),  # 7 passed in the same step
        ([8], 0, 0, 2),  # touched again: nothing
        ([2], 100, 100 + 50, 1),
    ]
    shaped_total = 0.0
    for touched, raw, shaped, charged in steps:
        _, reward, _, _, info = env.step(touched)
        assert reward == shaped and info["skipped_tiles"] == charged, (touched, reward, info)
        shaped_total += reward
    raw_total = sum(raw for _, raw, _, _ in steps)
    assert shaped_total == raw_total - 0.5 * 100 * 1  # less the penalty on tile 7, still skipped at the end


def test_driving_the_wrong_way_round_the_loop_is_charged_once_past_half_and_paid_back_tile_by_tile():
    env = envs.SkipPenalty(_Tiles(), penalty=1.0)
    env.reset()
    env.unwrapped.mark(0)
    env._update()
    rewards = [env.step([i])[1] for i in (9, 8, 7, 6, 5)]
    assert rewards == [100] * 4 + [100 - 100 * 4]  # 5 is half the loop ahead: 1-4 count as passed
    rewards = [env.step([i])[1] for i in (4, 3, 2, 1)]
    assert rewards == [200] * 4  # each paid back as the car reaches it


def frames_return(env) -> float:
    while not isinstance(env, envs.EpisodeFrames):
        env = env.env
    return env.episode_return


class _Wheels(gym.Env):
    """A car whose four wheels touch the road tiles each step is told to give; a step pays 1 and is 4 frames."""

    observation_space = gym.spaces.Discrete(1)
    action_space = gym.spaces.Discrete(1)

    def __init__(self):
        self.car = type("Car", (), {"wheels": [type("Wheel", (), {"tiles": set()})() for _ in range(4)]})()

    def reset(self, seed=None, options=None):
        return 0, {}

    def step(self, tiles_per_wheel):
        for wheel, tiles in zip(self.car.wheels, tiles_per_wheel):
            wheel.tiles = set(tiles)
        return 0, 1.0, False, False, {"frames": 4}


def test_a_step_that_ends_with_every_wheel_off_the_road_costs_the_penalty_for_each_of_its_frames():
    env = envs.OffRoadPenalty(_Wheels(), penalty=0.5)
    env.reset()
    # (the road tiles under each wheel at the step's end, the shaped reward: 1 less 0.5 x 4 frames off the road)
    steps = [
        ([{0}, {0}, {1}, {1}], 1.0, False),
        ([set(), set(), set(), {1}], 1.0, False),  # one wheel still on the road: not off it
        ([set(), set(), set(), set()], 1.0 - 2.0, True),
        ([set(), {2}, set(), set()], 1.0, False),
    ]
    for tiles, shaped, off in steps:
        _, reward, _, _, info = env.step(tiles)
        assert reward == shaped and info["off_road"] is off, (tiles, reward, info)


def test_the_offroad_penalty_wraps_outside_the_logged_raw_return_in_training_only():
    cfg = Config(offroad_penalty=0.5)
    env = envs.make_env_from_config(cfg)()
    names = wrappers(env)
    assert names.index("OffRoadPenalty") < names.index("EpisodeFrames")  # outer first: EpisodeFrames sees raw
    env.reset(seed=4)
    brake = envs.ACTION_SETS["default"].index((0.0, 0.0, 0.8))
    _, reward, _, _, info = env.step(brake)  # at the start, on the road
    assert not info["off_road"]
    for wheel in env.unwrapped.car.wheels:  # as on the grass: stock's contact listener adds a tile only as the
        wheel.tiles.clear()  # wheel first touches it, and the braked car stays where it stands
    before = frames_return(env)
    _, reward, _, _, info = env.step(brake)
    raw = frames_return(env) - before
    assert info["off_road"] and raw == pytest.approx(-0.1 * 4)  # stock's time charge: no tile is new
    assert reward == pytest.approx(raw - 0.5 * 4)
    assert_training_only(cfg, "OffRoadPenalty")


def test_the_skip_penalty_wraps_outside_the_logged_raw_return_in_training_only():
    cfg = Config(skip_penalty=1.0)
    env = envs.make_env_from_config(cfg)()
    names = wrappers(env)
    assert names.index("SkipPenalty") < names.index("EpisodeFrames")  # outer first: EpisodeFrames sees raw
    env.reset(seed=4)
    game = env.unwrapped
    brake = envs.ACTION_SETS["default"].index((0.0, 0.0, 0.8))
    env.step(brake)  # stock pays the tiles under the car at the start on the first step
    visited = {i for i, t in enumerate(game.road) if t.road_visited}
    assert visited <= {0, 1, 2, len(game.road) - 1}, visited
    for i in (10, 11):  # as if the car had cut across to tile 11, ahead of it on the first straight
        game.road[i].road_visited = True
        game.tile_visited_count += 1  # as stock's contact listener counts a first touch
    before = frames_return(env)
    _, reward, _, _, info = env.step(brake)
    now = {i for i, t in enumerate(game.road) if t.road_visited}
    touched = now - visited - {10, 11}  # by the car, rolling on at the start: the two set by hand pay nothing
    assert touched <= set(range(1, 10)), touched
    tile = 1000 / len(game.track)
    raw = -0.1 * 4 + len(touched) * tile
    assert frames_return(env) - before == pytest.approx(raw)  # the logged return: raw
    behind = set(range(1, 10)) - now
    assert len(behind) >= 6 and info["skipped_tiles"] == len(behind)
    assert reward == pytest.approx(raw - len(behind) * tile)
    assert_training_only(cfg, "SkipPenalty")


def test_road_contrast_spreads_the_road_band_by_its_factor_and_squeezes_the_rest_to_fit():
    assert np.array_equal(envs.contrast_table(1), np.arange(256))
    table = envs.contrast_table(8).astype(int)
    # By hand: the band 96..111 (16 levels) takes 8 * 16 = 128 output levels; the other 240 share the other
    # 128, a slope of 128 / 240 = 0.5333. Each level maps from its middle: 100 -> 96 * 0.5333 + 4.5 * 8 = 87.2.
    assert table[[0, 95, 96, 100, 102, 105, 111, 112, 191, 255]].tolist() == [
        0,
        50,
        55,
        87,
        103,
        127,
        175,
        179,
        221,
        255,
    ]
    assert (np.diff(table) >= 0).all()  # monotone: no two levels swap order


def test_road_contrast_shows_the_tiles_not_yet_touched_to_training_and_evaluation_alike():
    def road_levels(env, seed=5, steps=20):
        obs, _ = env.reset(seed=seed)
        for t in range(steps):
            obs, *_ = env.step(0 if t % 3 else 1)  # gas, a touch of brake: straight up the first stretch
        frame = obs[-1]
        return set(frame[0:60, 48].tolist()), set(frame[78:84, 48].tolist())  # ahead of the car; behind it

    ahead, behind = road_levels(envs.make_env(envs.FAST_ID)())
    # stock: the untouched tiles ahead are 0, 2 and 5 levels above the touched road grey behind
    assert len(behind) == 1 and {min(ahead), max(ahead)} == {min(behind), min(behind) + 5}
    cfg = Config(road_contrast=8)
    for env in (envs.make_env_from_config(cfg)(), make_eval_env(cfg), make_eval_env(cfg, fast=True)):
        ahead, behind = road_levels(env)
        assert "RoadContrast" in wrappers(env)
        assert len(behind) == 1 and max(ahead) - min(behind) == 127 - 87  # the 5 levels are 40 now


def test_a_reversed_start_leaves_the_car_mid_lap_facing_back_over_road_it_is_taken_to_have_driven():
    gas = envs.ACTION_SETS["default"].index((0.0, 1.0, 0.0))
    # the draw below 0.999 on these seeds; the skip penalty sees the visited tiles as driven, not skipped
    env = envs.make_env_from_config(Config(reverse_starts=0.999, skip_penalty=1))()
    for seed in (5, 6):
        _, info = env.reset(seed=seed)
        game = env.unwrapped
        points, betas = envs.track_arrays(game.track)
        nearest, back = envs.facing_back(game.car.hull, points, betas)
        visited = [t.road_visited for t in game.road]
        n = len(visited)
        assert info["reversed_start"] and back and n // 2 <= nearest <= n * 7 // 8 + 1
        assert all(visited[: nearest - 1]) and not any(visited[nearest + 3 :])  # all up to the car, none past it
        assert envs.heading_error(game.car.hull.angle, betas[nearest]) > np.radians(170)
        touched = [tuple(game.road[i].color) for i in range(nearest - 1)]
        assert set(touched) == {tuple(game.road_color)}  # drawn as touched road, the stripes gone
        env.step(gas)  # the first step pays for the tile under the car's tail, as a stock start does
        for _ in range(6):  # straight on: the wrong way, over visited tiles, so only the time is charged
            _, reward, _, _, info = env.step(gas)
            assert reward == pytest.approx(-0.4) and info["reversed_start"]  # 4 frames at -0.1, no tile
            assert info["skipped_tiles"] == 0
    shares = []
    half = envs.make_env_from_config(Config(reverse_starts=0.5))()
    for seed in range(20):
        shares.append(half.reset(seed=seed)[1]["reversed_start"])
    assert 4 <= sum(shares) <= 16  # a share, drawn from the env's own generator
    assert "ReversedStart" not in wrappers(make_eval_env(Config(reverse_starts=0.5)))
    assert "ReversedStart" not in wrappers(envs.make_env_from_config(Config())())


def test_the_spin_limit_waits_for_a_reversed_start_to_face_the_road_s_way_before_it_counts():
    left = envs.ACTION_SETS["default"].index((-1.0, 0.0, 0.0))
    env = envs.make_env_from_config(Config(reverse_starts=0.999, spin_frames=12))()
    env.reset(seed=5)
    for _ in range(10):  # standing still, facing back for 40 frames: never ended
        *_, terminated, truncated, info = env.step(envs.ACTION_SETS["default"].index((0.0, 0.0, 0.8)))
        assert not (terminated or truncated) and info["reversed_start"]
    game = env.unwrapped
    points, betas = envs.track_arrays(game.track)
    turned, steps = False, 0
    while not turned:  # gas and full left lock until the nose is within 90 degrees of the road's way
        env.step(envs.ACTION_SETS["default"].index((0.0, 1.0, 0.0)) if steps % 2 else left)
        turned, steps = not envs.facing_back(game.car.hull, points, betas)[1], steps + 1
        assert steps < 100
    assert not env.get_wrapper_attr("waiting")
