"""The car's drawing for state pixels: stock's `Car.draw(..., draw_particles=False)` with the vertices
computed in numpy.

Stock transforms each of the car's ~40 vertices in Python, one Box2D and one pygame call per vertex, which
costs more than the polygons' own filling. Here every vertex is transformed at once in stock's arithmetic:
Box2D's body transform in float32, as its C++ computes it (tests/test_car_racing.py checks the coordinates
against stock's, bit for bit), then the rotation, zoom and translation as `_project` does for the road. The
polygons are still filled by pygame.draw.polygon, in stock's order and colours.
"""

from __future__ import annotations

import math

import numpy as np
import pygame
from gymnasium.envs.box2d import car_dynamics

_WHITE_W = car_dynamics.WHEEL_W * car_dynamics.SIZE
_WHITE_R = car_dynamics.WHEEL_R * car_dynamics.SIZE


def _stripe(phase: float) -> np.ndarray | None:
    """A wheel's white stripe in wheel coordinates, as stock computes it, or None where stock draws none."""
    a1, a2 = phase, phase + 1.2
    s1, s2, c1, c2 = math.sin(a1), math.sin(a2), math.cos(a1), math.cos(a2)
    if s1 > 0 and s2 > 0:
        return None
    if s1 > 0:
        c1 = np.sign(c1)
    if s2 > 0:
        c2 = np.sign(c2)
    # Box2D takes the vertices as float32, as stock's `trans * v` converts them.
    return np.array(
        [(-_WHITE_W, _WHITE_R * c1), (_WHITE_W, _WHITE_R * c1), (_WHITE_W, _WHITE_R * c2), (-_WHITE_W, _WHITE_R * c2)],
        dtype=np.float32,
    )


class CarDrawer:
    """Draws one car; built once per car, since its fixtures' shapes are fixed."""

    def __init__(self, car):
        self.car = car
        self.bodies = list(car.drawlist)
        # Every fixture's vertices in one array, each row tagged with its body, in stock's drawing order.
        fixtures = [
            (b, np.array(f.shape.vertices, dtype=np.float32)) for b, obj in enumerate(self.bodies) for f in obj.fixtures
        ]
        self.local = np.concatenate([v for _, v in fixtures])
        self.owner = np.concatenate([np.full(len(v), b) for b, v in fixtures])
        self.sizes = [(b, len(v)) for b, v in fixtures]
        self.wheels = [b for b, obj in enumerate(self.bodies) if "phase" in obj.__dict__]

    def polygons(self, zoom: float, translation, rotation: tuple[float, float]) -> list[tuple[list, list]]:
        """(colour, screen points) of every polygon stock's Car.draw fills, in its order, for a rotation
        (cos, sin) from `_rotation`."""
        stripes = {b: _stripe(self.bodies[b].phase) for b in self.wheels}
        stripes = {b: v for b, v in stripes.items() if v is not None}
        local, owner = self.local, self.owner
        if stripes:
            local = np.concatenate([local, *stripes.values()])
            owner = np.concatenate([owner, np.repeat(list(stripes), 4)])
        # b2Mul(body.transform, v) for every vertex, in float32 as Box2D's C++ computes it
        t = [b.transform for b in self.bodies]
        pose = np.array([(x.q.c, x.q.s, x.position[0], x.position[1]) for x in t], dtype=np.float32)[owner]
        c, s, px, py = pose.T
        wx = ((c * local[:, 0] - s * local[:, 1]) + px).astype(np.float64)
        wy = ((s * local[:, 0] + c * local[:, 1]) + py).astype(np.float64)
        cos, sin = rotation
        x = ((cos * wx - sin * wy) * zoom + translation[0]).tolist()
        y = ((sin * wx + cos * wy) * zoom + translation[1]).tolist()
        points = list(zip(x, y))
        colors = [[int(c * 255) for c in obj.color] for obj in self.bodies]
        stripe_at = {b: len(self.local) + 4 * k for k, b in enumerate(stripes)}
        out, at = [], 0
        for b, n in self.sizes:
            out.append((colors[b], points[at : at + n]))
            at += n
            if b in stripe_at:  # stock draws a wheel's stripe right after the wheel's polygon
                k = stripe_at[b]
                out.append((list(car_dynamics.WHEEL_WHITE), points[k : k + 4]))
        return out

    def draw(self, surface, zoom: float, translation, rotation: tuple[float, float]) -> None:
        """Stock's Car.draw without particles."""
        for color, points in self.polygons(zoom, translation, rotation):
            pygame.draw.polygon(surface, color=color, points=points)
