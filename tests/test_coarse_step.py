"""Warnings before a run whose step is too coarse for the motion (docs/theory.md)."""

import math
import warnings

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.integrate._simulate import time_to_contact


def test_time_to_contact_is_the_free_fall_time():
    # g = 1, v = 0, a = -9.81: t = sqrt(2 / 9.81); thrown upwards at 2 m/s from 0.5 m
    t = time_to_contact([1.0, 0.5, 0.0, 2.0], [0.0, 2.0, -1.0, 1.0], [-9.81, -9.81, 0.0, 0.0])
    up = (2.0 + math.sqrt(4.0 + 2 * 9.81 * 0.5)) / 9.81
    np.testing.assert_allclose(t, [math.sqrt(2 / 9.81), up, 0.0, np.inf], rtol=1e-12)


def test_ball_with_a_step_coarser_than_its_fall_is_warned_about():
    with pytest.warns(RuntimeWarning, match=r"reaches constraint 1 \(floor y >= 0\) after "
                      r"about 0\.452 s"):
        fc.simulate(fc.scenarios.load("bouncing-ball", h=0.5), n_steps=20)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fc.simulate(fc.scenarios.load("bouncing-ball", h=1e-3), n_steps=20)
