"""a3c.tools.episodes: the geometry and the outcome of an episode, by hand, and one real episode."""

import math

import numpy as np
import pytest

from a3c.tools.episodes import classify, runs_of, track_turn
from envs import heading_error


def test_heading_error_is_the_angle_between_nose_and_road():
    assert heading_error(1.0, 1.0) == pytest.approx(0.0)
    assert heading_error(1.0 + math.pi, 1.0) == pytest.approx(math.pi)
    # across the wrap: 0.1 and 2 pi - 0.1 are 0.2 apart, either way round
    assert heading_error(0.1, 2 * math.pi - 0.1) == pytest.approx(0.2)
    assert heading_error(2 * math.pi - 0.1, 0.1) == pytest.approx(0.2)


def test_track_turn_in_degrees_over_five_tiles_either_side():
    # a track turning 0.1 rad per tile turns 1 rad = 57.3 degrees over 10 tiles
    betas = np.arange(40) * 0.1
    assert track_turn(betas, 20) == pytest.approx(math.degrees(1.0))
    # a straight whose heading sits at the +-pi seam does not turn at all
    seam = np.array([math.pi - 0.01] * 10 + [-math.pi + 0.01] * 10)
    assert track_turn(seam, 7) == pytest.approx(math.degrees(0.02), abs=1e-6)  # tiles 2 and 12


def test_runs_of_consecutive_tiles():
    assert runs_of([3, 4, 9, 10, 11, 20]) == [[3, 4], [9, 10, 11], [20]]
    assert runs_of([]) == []


@pytest.mark.parametrize(
    "visited, furthest, terminated, off, backwards, outcome",
    [
        ([1, 1, 1, 1], 3, True, False, 0, "clean"),
        ([1, 1, 0, 0], 1, True, True, 0, "off playfield"),
        ([1, 0, 1, 0], 2, False, False, 0, "skipped"),  # tile 1 left behind the furthest one reached
        ([1, 1, 0, 0], 1, False, False, 0, "short"),  # nothing behind: it just did not get there
        ([1, 1, 0, 0], 1, False, False, 25, "wrong way"),
        ([1, 1, 0, 0], 1, False, False, 24, "short"),
    ],
)
def test_outcomes(visited, furthest, terminated, off, backwards, outcome):
    assert classify(np.array(visited, dtype=bool), furthest, terminated, off, backwards) == outcome


def test_a_car_that_never_moves_is_short_and_scores_its_first_tiles():
    """Braking from the start: the car stands on the first tile or two for 1,000 frames, never turns, never
    leaves the road, and scores (tiles touched) x 1000 / tiles - 0.1 x 1000."""
    from a3c.config import Config
    from a3c.evaluate import make_eval_env
    from a3c.tools.episodes import play

    env = make_eval_env(Config(), fast=True)
    brake = 1  # the default action set: accelerate, brake, left, right
    r = play(env, lambda obs: brake, seed=3)
    env.close()
    assert r["frames"] == 1000 and r["outcome"] == "short"
    assert 1 <= r["visited"] <= 3 and r["skipped"] == [] and r["spins"] == [] and r["off_road_share"] == 0
    assert r["return"] == pytest.approx(r["visited"] * 1000 / r["tiles"] - 100, abs=1e-6)


def test_each_lost_lap_gets_one_cause_and_its_cost():
    """The cost is counted against the clean laps' mean: here (930 + 920) / 2 = 925."""
    from a3c.tools.episodes import cause, causes

    def ep(ret, outcome, spins=(), skipped=()):
        return {"return": ret, "outcome": outcome, "spins": list(spins), "skipped": list(skipped)}

    spin = {"turn_degrees": 120.0, "speed": 70.0}
    results = [
        ep(930.0, "clean"),
        ep(920.0, "clean"),
        ep(600.0, "wrong way", [spin]),
        ep(880.0, "skipped", [spin], [{"tiles": [5], "turn_degrees": 3.0}]),
        ep(890.0, "skipped", [], [{"tiles": [7, 8], "turn_degrees": 130.0}]),
        ep(895.0, "skipped", [], [{"tiles": [9], "turn_degrees": 20.0}]),
    ]
    assert [cause(r) for r in results] == [
        "clean",
        "clean",
        "wrong way after a spin",
        "skipped after a spin",  # the spin comes first, wherever the tiles were
        "skipped: a hairpin cut",
        "skipped: a bend under 60°",
    ]
    lines = causes(results)
    assert "against 925.0" in lines[0]
    assert lines[1].split()[:4] == ["wrong", "way", "after", "a"] and lines[1].split()[-1] == "325"  # 925 - 600
    assert lines[-1].split()[0] == "clean" and lines[-1].split()[-1] == "0"  # +5 and -5
