"""envs/car.py against gymnasium's own Car.draw: the same vertices to the last bit, the same pixels."""

from __future__ import annotations

import math

import Box2D
import numpy as np
import pygame
import pytest
from gymnasium.envs.box2d.car_dynamics import Car

from envs.car import CarDrawer
from envs.car_racing import _rotation


def stock_polygons(car: Car, zoom, translation, angle) -> list[tuple[list, list]]:
    """The polygons gymnasium's own Car.draw fills (one vertex at a time through Box2D and pygame), recorded."""
    out = []
    fill = pygame.draw.polygon
    pygame.draw.polygon = lambda surface, color, points: out.append((list(color), list(points)))
    try:
        car.draw(None, zoom, translation, angle, draw_particles=False)
    finally:
        pygame.draw.polygon = fill
    return out


def driven_cars(seed: int, frames: int):
    """A car on an empty world, driven, skidding and spinning its wheels at random; yields it every frame."""
    rng = np.random.default_rng(seed)
    world = Box2D.b2World((0, 0))
    car = Car(world, rng.uniform(-math.pi, math.pi), rng.uniform(-50, 50), rng.uniform(-50, 50))
    for i in range(frames):
        if i % 25 == 0:
            steer, gas, brake = rng.uniform(-1, 1), rng.uniform(0, 1), rng.uniform(0, 1) * (rng.random() < 0.3)
        car.steer(steer)
        car.gas(gas)
        car.brake(brake)
        car.step(1 / 50)
        world.Step(1 / 50, 6 * 30, 2 * 30)
        yield car


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vertices_are_stocks_to_the_last_bit(seed):
    rng = np.random.default_rng(100 + seed)
    checked = 0
    for car in driven_cars(seed, 200):
        angle, zoom = rng.uniform(-8, 8), rng.uniform(2, 30)
        translation = (rng.uniform(-200, 1200), rng.uniform(-200, 1000))
        rotation = _rotation(angle)
        if rotation is None:  # FastCarRacing draws these with stock's Car.draw
            continue
        assert CarDrawer(car).polygons(zoom, translation, rotation) == stock_polygons(car, zoom, translation, angle)
        checked += 1
    assert checked == 200


def test_stripes_come_and_go_as_the_wheels_turn():
    """Stock draws a wheel's stripe only for some phases: a check that both cases were met above."""
    counts = {len(CarDrawer(car).polygons(16.2, (500.0, 200.0), (1.0, 0.0))) for car in driven_cars(0, 200)}
    assert min(counts) < max(counts) <= 8 + 4


def test_pixels_are_stocks():
    drawer = None
    for i, car in enumerate(driven_cars(5, 120)):
        drawer = drawer or CarDrawer(car)
        angle = -car.hull.angle
        zoom = 16.2  # the camera follows the car as CarRacing's does
        follow = pygame.math.Vector2(-car.hull.position[0] * zoom, -car.hull.position[1] * zoom).rotate_rad(angle)
        translation = (500.0 + follow[0], 200.0 + follow[1])
        if i % 5 or _rotation(angle) is None:
            continue
        ours, theirs = pygame.Surface((1000, 800)), pygame.Surface((1000, 800))
        drawer.draw(ours, zoom, translation, _rotation(angle))
        car.draw(theirs, zoom, translation, angle, False)
        assert pygame.surfarray.array2d(ours).any()
        assert np.array_equal(pygame.surfarray.array2d(ours), pygame.surfarray.array2d(theirs)), i
