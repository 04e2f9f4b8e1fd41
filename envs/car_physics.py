"""The car's physics step, stock's arithmetic without numpy's scalar calls.

Stock's `Car.step` runs once a frame, in Python, for each of the four wheels, and its `gas` clips with
`np.clip`. On a Python scalar `np.clip` costs several microseconds, and `np.sign`, `np.sqrt` and
`np.square` each cost more than the arithmetic they do. Box2D's vectors cost a SWIG call per subscript.

Stock's `step()` makes every control a float64 (`action.astype(np.float64)`, or the discrete set's float
products), and Box2D hands back Python floats. So every quantity in stock's car step is an IEEE double, and
the same operations in the same order on Python floats give the same bits. This class keeps stock's code
line for line and swaps only those calls for exact equivalents:
- `np.clip(x, 0, 1)`, `np.sign(x)`: the same values, NaN and the zeros included (`np.sign(-0.0)` is +0.0);
- `np.sqrt(np.square(a) + np.square(b))`: `math.sqrt(a * a + b * b)`, both correctly rounded;
- `v[0]`, `v[1]` on a Box2D vector: `v.x`, `v.y`, the same float.

The controls are stored as Python floats. A caller that bypasses `step()` and hands the car a float32 would
get stock's arithmetic in doubles here, where stock's numpy would compute parts of it in float32; the env's
`step()` never does. tests/test_car_racing.py checks every wheel and body against stock's, bit for bit, frame
by frame.
"""

from __future__ import annotations

import math

from gymnasium.envs.box2d import car_dynamics
from gymnasium.envs.box2d.car_dynamics import ENGINE_POWER, FRICTION_LIMIT, SIZE, WHEEL_MOMENT_OF_INERTIA

_OSCILLATION_CUT = 205000 * SIZE * SIZE  # stock's coefficient, evaluated as stock's expression evaluates it


def _sign(x: float) -> float:
    """np.sign for a double."""
    if x > 0:
        return 1.0
    if x < 0:
        return -1.0
    return 0.0 if x == 0 else x


class Car(car_dynamics.Car):
    """Stock's car; FastCarRacing turns each new car into one of these (`adopt`)."""

    @classmethod
    def adopt(cls, car: car_dynamics.Car) -> Car:
        car.__class__ = cls
        return car

    def gas(self, gas):
        gas = float(gas)
        if not gas >= 0:  # np.clip: below 0 is 0, NaN stays NaN
            gas = 0.0 if gas < 0 else gas
        elif gas > 1:
            gas = 1.0
        for w in self.wheels[2:4]:
            diff = gas - w.gas
            diff = min(diff, 0.1)
            w.gas += diff

    def brake(self, b):
        super().brake(float(b))

    def steer(self, s):
        super().steer(float(s))

    def step(self, dt):
        for w in self.wheels:
            joint = w.joint
            off = w.steer - joint.angle
            joint.motorSpeed = _sign(off) * min(50.0 * abs(off), 3.0)

            grass = True
            friction_limit = FRICTION_LIMIT * 0.6
            for tile in w.tiles:
                friction_limit = max(friction_limit, FRICTION_LIMIT * tile.road_friction)
                grass = False

            forw = w.GetWorldVector((0, 1))
            side = w.GetWorldVector((1, 0))
            v = w.linearVelocity
            forw_x, forw_y, side_x, side_y, v_x, v_y = forw.x, forw.y, side.x, side.y, v.x, v.y
            vf = forw_x * v_x + forw_y * v_y
            vs = side_x * v_x + side_y * v_y

            w.omega += dt * ENGINE_POWER * w.gas / WHEEL_MOMENT_OF_INERTIA / (abs(w.omega) + 5.0)
            self.fuel_spent += dt * ENGINE_POWER * w.gas

            if w.brake >= 0.9:
                w.omega = 0
            elif w.brake > 0:
                BRAKE_FORCE = 15
                dir = -_sign(w.omega)
                val = BRAKE_FORCE * w.brake
                if abs(val) > abs(w.omega):
                    val = abs(w.omega)
                w.omega += dir * val
            w.phase += w.omega * dt

            vr = w.omega * w.wheel_rad
            f_force = -vf + vr
            p_force = -vs

            f_force *= _OSCILLATION_CUT
            p_force *= _OSCILLATION_CUT
            force = math.sqrt(f_force * f_force + p_force * p_force)

            if abs(force) > 2.0 * friction_limit:
                if w.skid_particle and w.skid_particle.grass == grass and len(w.skid_particle.poly) < 30:
                    w.skid_particle.poly.append((w.position[0], w.position[1]))
                elif w.skid_start is None:
                    w.skid_start = w.position
                else:
                    w.skid_particle = self._create_particle(w.skid_start, w.position, grass)
                    w.skid_start = None
            else:
                w.skid_start = None
                w.skid_particle = None

            if abs(force) > friction_limit:
                f_force /= force
                p_force /= force
                force = friction_limit
                f_force *= force
                p_force *= force

            w.omega -= dt * f_force * w.wheel_rad / WHEEL_MOMENT_OF_INERTIA

            w.ApplyForceToCenter((p_force * side_x + f_force * forw_x, p_force * side_y + f_force * forw_y), True)
