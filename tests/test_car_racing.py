"""FastCarRacing returns exactly what gymnasium's CarRacing returns: same bytes, rewards and episode ends.

Each test steps the stock class and the fast one side by side. If the installed gymnasium changes CarRacing in
a way FastCarRacing does not follow, these fail; they are the check behind envs.car_racing.VERIFIED_GYMNASIUM.
"""

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.box2d.car_dynamics import Car
from gymnasium.envs.box2d.car_racing import PLAYFIELD, CarRacing

import envs
from envs.car_racing import FastCarRacing

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def stock_repeat(env, action, k):
    """k stock steps, summed the way gymnasium's RepeatAction sums them, stopping at the end."""
    total = 0.0
    for _ in range(k):
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        if terminated or truncated:
            break
    return obs, (total if k > 1 else reward), terminated, truncated


def random_actions(rng, continuous, n):
    if continuous:
        return [rng.uniform([-1, 0, 0], [1, 1, 1]).astype(np.float32) for _ in range(n)]
    return [int(a) for a in rng.integers(0, 5, n)]


def assert_same_run(stock, fast, k, actions):
    for t, action in enumerate(actions):
        expected = stock_repeat(stock, action, k)
        got = fast.step(action)
        assert np.array_equal(got[0], expected[0]), f"observation differs at agent step {t}"
        assert got[1] == expected[1], f"reward differs at agent step {t}: {got[1]} != {expected[1]}"
        assert got[2:4] == expected[2:4], f"episode end differs at agent step {t}"
        if expected[2] or expected[3]:
            return t
    return None


@pytest.mark.parametrize(
    "k, continuous, domain_randomize",
    [(1, True, False), (2, True, True), (4, True, False), (4, False, True), (1, False, False)],
)
def test_byte_identical_across_steps_and_resets(k, continuous, domain_randomize):
    kwargs = {"continuous": continuous, "domain_randomize": domain_randomize}
    stock, fast = CarRacing(**kwargs), FastCarRacing(action_repeat=k, **kwargs)
    rng = np.random.default_rng(k)
    for seed in (11 + k, 23 + k):  # the second reset checks that nothing leaks from the first episode
        obs_s, _ = stock.reset(seed=seed)
        obs_f, _ = fast.reset(seed=seed)
        assert np.array_equal(obs_s, obs_f), "reset observation differs"
        # 60 agent steps from reset cover the zoom-in animation of the first 50 frames at every k.
        assert_same_run(stock, fast, k, random_actions(rng, continuous, 60 if seed == 23 + k else 90))
    # reset without a seed continues the env's own RNG on both
    assert np.array_equal(stock.reset()[0], fast.reset()[0])


def test_time_limit_ends_on_the_same_frame():
    # 1000 frames at repeat 3: 333 steps of 3 frames, then a last step of 1 frame that truncates.
    stock, fast = gym.make("CarRacing-v3"), gym.make(envs.FAST_ID, action_repeat=3)
    stock.reset(seed=5)
    fast.reset(seed=5)
    action = np.zeros(3, dtype=np.float32)  # standing still: only the clock can end the episode
    end = assert_same_run(stock, fast, 3, [action] * 400)
    assert end == 333
    assert fast.unwrapped.episode_frames == 1000


def test_leaving_the_playfield_ends_mid_repeat():
    stock, fast = CarRacing(), FastCarRacing(action_repeat=8)
    for env in (stock, fast):
        env.reset(seed=2)
        # Put the car just inside the boundary, heading out of it (angle 0 points along +y).
        env.car.destroy()
        env.car = Car(env.world, 0.0, 0.0, PLAYFIELD - 3.0)
    end = assert_same_run(stock, fast, 8, [np.array([0.0, 1.0, 0.0], dtype=np.float32)] * 40)
    assert end is not None and abs(fast.car.hull.position[1]) > PLAYFIELD
    assert fast.episode_frames % 8 != 0, "the episode should end inside an action repeat"


def test_render_modes_match_stock():
    stock, fast = CarRacing(render_mode="rgb_array"), FastCarRacing(action_repeat=2, render_mode="rgb_array")
    stock.reset(seed=9)
    fast.reset(seed=9)
    assert_same_run(stock, fast, 2, [np.array([0.2, 0.5, 0.0], dtype=np.float32)] * 20)
    assert np.array_equal(stock.render(), fast.render())
    human = FastCarRacing(action_repeat=2, render_mode="human")
    human.reset(seed=9)
    human.step(np.array([0.0, 0.5, 0.0], dtype=np.float32))
    human.close()


def test_a_dashboard_drawn_past_its_rows_gives_stocks_frame_too(monkeypatch):
    """The frame is flipped and downscaled in one pass that reads the dashboard's rows from the flipped frame
    and the rest from the canvas. A bar that grows past those rows (a wheel spinning at 2,000 rad/s) is
    seen, and that frame is drawn the whole way, as stock draws it; the next frame is back on the one pass."""
    from envs import gfx

    if gfx.native() is None:
        pytest.skip("no compiled library: pygame flips and scales")
    passes = []
    one_pass = gfx.smooth_flipped
    monkeypatch.setattr(gfx, "smooth_flipped", lambda *a: passes.append(1) or one_pass(*a))
    stock, fast = CarRacing(), FastCarRacing()
    stock.reset(seed=4)
    fast.reset(seed=4)
    assert_same_run(stock, fast, 1, [np.array([0.0, 1.0, 0.0], dtype=np.float32)] * 60)
    normal = fast.car.wheels[0].omega
    passes_per_frame = []
    for omega in (2000.0, normal):
        for env in (stock, fast):
            env.car.wheels[0].omega = omega
        passes.clear()
        assert np.array_equal(fast._render("state_pixels"), CarRacing._render(stock, "state_pixels"))
        passes_per_frame.append(len(passes))
    assert passes_per_frame == [0, 1]


def test_registered_and_wrappable():
    env = gym.make(envs.FAST_ID, action_repeat=4, max_episode_steps=10)  # TimeLimit counts agent steps
    env.reset(seed=0)
    for _ in range(10):
        *_, truncated, info = env.step(np.zeros(3, dtype=np.float32))
    assert truncated and info["frames"] == 4
    assert isinstance(env.unwrapped, FastCarRacing) and env.unwrapped.action_repeat == 4
    with pytest.raises(ValueError, match="action_repeat"):
        FastCarRacing(action_repeat=0)


def test_numpy_projection_is_bit_identical_to_pygame_rotation():
    import math

    import pygame

    from envs.car_racing import _project, _rotation

    rng = np.random.default_rng(0)
    points = rng.uniform(-400, 400, (500, 2))
    angles = list(rng.uniform(-10, 10, 200)) + [k * math.pi / 2 + d for k in range(-4, 5) for d in (0, 1e-7, 3e-5)]
    for angle in angles:
        rotation = _rotation(angle)
        if rotation is None:  # pygame's exact right-angle case: FastCarRacing falls back to stock drawing
            assert abs(math.remainder(angle, math.pi / 2)) < 1e-4
            continue
        x, y = _project(points[None], 16.2, (500.0, 200.0), rotation)
        for (px, py), sx, sy in zip(points[:20], x[0, :20], y[0, :20]):
            v = pygame.math.Vector2((px, py)).rotate_rad(angle)
            assert (v[0] * 16.2 + 500.0, v[1] * 16.2 + 200.0) == (sx, sy), angle


def test_pure_python_drawing_is_identical_too(monkeypatch):
    """Without a C compiler (or with A3C_NATIVE_GFX=0) FastCarRacing draws with pygame: same bytes."""
    from envs import gfx

    monkeypatch.setattr(gfx, "native", lambda: None)
    stock, fast = CarRacing(domain_randomize=True), FastCarRacing(action_repeat=4, domain_randomize=True)
    assert np.array_equal(stock.reset(seed=31)[0], fast.reset(seed=31)[0])
    assert_same_run(stock, fast, 4, random_actions(np.random.default_rng(31), True, 40))


def test_compiled_culling_matches_numpys():
    from envs import car_racing, gfx

    if gfx.native() is None:
        pytest.skip("no compiled library")
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, y = rng.uniform(-1500, 2500, (300, 4)), rng.uniform(-1500, 2300, (300, 4))
        expected = car_racing._visible_numpy(x, y)
        assert 0 < len(expected) < 300
        assert car_racing._visible(x, y).tolist() == expected.tolist()


def physics_state(env) -> bytes:
    """Every number the car's physics carries from frame to frame, as the bytes of float64s."""
    car = env.car
    values = [car.fuel_spent, len(car.particles)]
    for body in car.drawlist:
        values += [*body.position, body.angle, *body.linearVelocity, body.angularVelocity]
    for w in car.wheels:
        values += [w.omega, w.phase, w.gas, w.brake, w.steer, w.joint.motorSpeed, len(w.tiles)]
    return np.array(values, dtype=np.float64).tobytes()


def test_the_cars_physics_is_stocks_bit_for_bit():
    """envs/car_physics.py redoes stock's wheel step without numpy's scalar calls. Driven hard enough to skid,
    to lock the wheels and to brake softly, on the road and off it, every wheel and body stays stock's to the
    bit, frame by frame: one different rounding would grow into a different pose within frames."""
    stock, fast = CarRacing(), FastCarRacing()
    rng = np.random.default_rng(5)
    skids = locked = soft = grass = 0
    for seed in (3, 8):
        stock.reset(seed=seed)
        fast.reset(seed=seed)
        for t in range(400):
            phase = (t // 40) % 4  # full gas and steering, then a locking brake, a soft one, and random driving
            if phase == 0:
                action = np.array([rng.choice([-1.0, 1.0]), 1.0, 0.0])
            elif phase == 1:
                action = np.array([0.0, 0.0, 0.95])
            elif phase == 2:
                action = np.array([rng.uniform(-1, 1), 0.3, 0.4])
            else:
                action = rng.uniform([-1, -0.5, 0], [1, 1.5, 1]).astype(np.float32)  # gas outside [0, 1] is clipped
            expected, got = stock.step(action), fast.step(action)
            assert physics_state(fast) == physics_state(stock), f"seed {seed}, frame {t}"
            assert got[1] == expected[1] and np.array_equal(got[0], expected[0])
            skids += any(w.skid_particle is not None for w in fast.car.wheels)
            locked += action[2] >= 0.9
            soft += 0 < action[2] < 0.9
            grass += any(not w.tiles for w in fast.car.wheels)
            if expected[2]:
                break
    assert type(fast.car).__module__ == "envs.car_physics"
    assert skids > 20 and locked > 20 and soft > 20 and grass > 20, (skids, locked, soft, grass)
