"""FieldMatcher.align: the pose and fitness of FieldMatcher.match without its statistics (the
recovery follows candidate poses with it), on a fabricated room."""

import math

import numpy as np
import pytest

from fgloc.maps.grid import OccupancyGrid
from fgloc.match.field import FieldMatcher
from fgloc.match.search import aligned


@pytest.mark.parametrize("redescend", [None, (0.3, 0.05)])
def test_align_gives_the_pose_and_fitness_of_match(redescend):
    data = np.zeros((80, 120), np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    data[30:50, 60] = 100  # a wall stub, so that the match is not degenerate
    m = FieldMatcher(OccupancyGrid(data, 0.1), redescend=redescend)
    rng = np.random.default_rng(1)
    ang = np.linspace(-math.pi, math.pi, 180, endpoint=False)
    pts = np.stack([np.cos(ang), np.sin(ang)], axis=1) * rng.uniform(0.5, 4.0, (180, 1))  # many points far from any wall
    fits = []
    for _ in range(20):
        guess = np.array([rng.uniform(2, 10), rng.uniform(2, 6), rng.uniform(-3, 3)])
        res = m.match(pts, guess)
        pose, fitness = m.align(pts, guess)
        np.testing.assert_array_equal(pose, res.pose)
        assert fitness == res.fitness
        assert aligned(m, pts, guess)[1] == res.fitness
        fits.append(fitness)
    assert 0.0 <= min(fits) < max(fits) <= 1.0  # the fitness varies over the guesses: the comparison is not vacuous
