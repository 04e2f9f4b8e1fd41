"""The car's drawing for state pixels: stock's `Car.draw(..., draw_particles=False)` with the vertices
computed in numpy.

Stock transforms each of the car's ~40 vertices in Python, one Box2D and one pygame call per vertex, which
costs more than the polygons' own filling. Here every vertex is transformed at once in stock's arithmetic:
Box2D's body transform in float32, as its C++ computes it (tests/test_car.py checks the coordinates
against stock's, bit for bit), then the rotation, zoom and translation as `_project` does for the road. The
polygons are still filled by pygame.draw.polygon, in stock's order and colours.
"""

from __future__ import annotations

import math

import numpy as np
import pygame
from gymnasium.envs.box2d import car_dynamics

_WHITE_W = car_dynamics.WHEEL_W * car_dynamics.SIZE


class CarDrawer:
    """Draws one car; built once per car, since its fixtures' shapes are fixed."""

    def __init__(self, car):
        self.car = car
        self.bodies = list(car.drawlist)
        # Every fixture's vertices in one array, each row tagged with its body, in stock's drawing order, then
        # four rows for each wheel's stripe, whose y is written every frame.
        fixtures = [
            (b, np.array(f.shape.vertices, dtype=np.float32)) for b, obj in enumerate(self.bodies) for f in obj.fixtures
        ]
        self.wheels = [b for b, obj in enumerate(self.bodies) if "phase" in obj.__dict__]
        stripe = np.array([(-_WHITE_W, 0), (_WHITE_W, 0), (_WHITE_W, 0), (-_WHITE_W, 0)], np.float32)
        self.local = np.concatenate([v for _, v in fixtures] + [stripe] * len(self.wheels)).T.copy()  # (2, vertices)
        self.stripe_at = len(self.local[0]) - 4 * len(self.wheels)
        self.owner = np.concatenate([np.full(len(v), b) for b, v in fixtures] + [np.full(4, b) for b in self.wheels])
        self.sizes = [(b, len(v)) for b, v in fixtures]

    def _stripe_ys(self) -> tuple[list[float], list[int]]:
        """The stripes' y in wheel coordinates, four per wheel as stock computes them, and the wheels (by
        position in `self.wheels`) that have one: stock draws none while both of its ends face away."""
        ys, shown = [], []
        for k, b in enumerate(self.wheels):
            a1 = self.bodies[b].phase
            a2 = a1 + 1.2
            s1, s2, c1, c2 = math.sin(a1), math.sin(a2), math.cos(a1), math.cos(a2)
            if s1 > 0 and s2 > 0:
                ys += (0.0, 0.0, 0.0, 0.0)
                continue
            if s1 > 0:
                c1 = np.sign(c1)
            if s2 > 0:
                c2 = np.sign(c2)
            y1, y2 = car_dynamics.WHEEL_R * c1 * car_dynamics.SIZE, car_dynamics.WHEEL_R * c2 * car_dynamics.SIZE
            ys += (y1, y1, y2, y2)
            shown.append(k)
        return ys, shown

    def polygons(self, zoom: float, translation, rotation: tuple[float, float]) -> list[tuple[list, list]]:
        """(colour, screen points) of every polygon stock's Car.draw fills, in its order, for a rotation
        (cos, sin) from `_rotation`."""
        ys, shown = self._stripe_ys()
        local = self.local
        local[1, self.stripe_at :] = ys  # Box2D takes the vertices as float32, as stock's `trans * v` converts them
        # b2Mul(body.transform, v) for every vertex, in float32 as Box2D's C++ computes it: x = c*vx - s*vy + px
        # and y = s*vx + c*vy + py, as (c, s)*vx + (-s, c)*vy + (px, py); a - b and a + (-b) are the same bits.
        t = [b.transform for b in self.bodies]
        q, p = [x.q for x in t], [x.position for x in t]
        c, s = [r.c for r in q], [r.s for r in q]
        pose = np.array([c, s, [-v for v in s], c, [v.x for v in p], [v.y for v in p]], dtype=np.float32)[:, self.owner]
        world = ((pose[0:2] * local[0] + pose[2:4] * local[1]) + pose[4:6]).astype(np.float64)
        cos, sin = rotation
        turn = np.array([[cos], [sin]]) * world[0] + np.array([[-sin], [cos]]) * world[1]
        x, y = (turn * zoom + np.array([[translation[0]], [translation[1]]])).tolist()
        points = list(zip(x, y))
        colors = [[int(c * 255) for c in obj.color] for obj in self.bodies]
        stripe_of = {self.wheels[k]: self.stripe_at + 4 * k for k in shown}
        out, at = [], 0
        for b, n in self.sizes:
            out.append((colors[b], points[at : at + n]))
            at += n
            k = stripe_of.get(b)
            if k is not None:  # stock draws a wheel's stripe right after the wheel's polygon
                out.append((list(car_dynamics.WHEEL_WHITE), points[k : k + 4]))
        return out

    def draw(self, surface, zoom: float, translation, rotation: tuple[float, float]) -> None:
        """Stock's Car.draw without particles."""
        for color, points in self.polygons(zoom, translation, rotation):
            pygame.draw.polygon(surface, color=color, points=points)
