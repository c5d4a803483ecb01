"""The curation math against hand-computed values."""
import math

import numpy as np
import pytest

from tasks.curate import metrics
from tasks.geometry import quaternion_xyzw_to_matrix


def test_bgts_hand_computed_with_zero_motion_steps():
    o = [(0, 0), (1, 0), (1, 0), (2, 1)]  # u = (1,0), (0,0), (1,1)
    q = [(0, 0), (1, 0), (2, 0), (2, 0)]  # b = (1,0), (1,0), (0,0)
    assert metrics.bgts(o, q) == pytest.approx(1 / 3)  # cos 1, then two zero-displacement steps count 0


def test_bgts_opposite_and_diagonal():
    o = [(0, 0), (0, 1), (1, 1)]  # u = (0,1), (1,0)
    q = [(0, 0), (0, -1), (1, 0)]  # b = (0,-2)/2, (1,1)
    assert metrics.bgts(o, q) == pytest.approx((-1 + 1 / math.sqrt(2)) / 2)


def test_bgts_degenerate_lengths():
    assert metrics.bgts([(3, 4)], [(1, 1)]) == 0.0
    assert metrics.bgts(np.zeros((5, 2)), np.zeros((5, 2))) == 0.0
    with pytest.raises(ValueError, match="4 frames, background track 3"):
        metrics.bgts(np.zeros((4, 2)), np.zeros((3, 2)))


def test_travel_distance():
    assert metrics.travel_distance([(0, 0, 0), (3, 4, 0), (3, 4, 12)]) == pytest.approx(17.0)
    assert metrics.travel_distance([(1, 2, 3)]) == 0.0


def _x(values):
    return np.array([[v, 0.0, 0.0] for v in values])


@pytest.mark.parametrize(
    "xs, expected",
    [
        ([5.0], [5.0]),
        ([0.0, 6.0], [0.0, 6.0]),
        ([0.0, 3.0, 9.0], [0.0, 4.0, 9.0]),
        ([0.0, 3.0, 9.0, 12.0], [0.0, 4.0, 8.0, 12.0]),
        ([0.0, 1.0, 4.0, 9.0, 16.0], [0.0, 5 / 3, 6.0, 29 / 3, 16.0]),
        # long: interior frames use the full 5-frame window, e.g. t=3: (1+4+9+16+25)/5 = 11
        ([0, 1, 4, 9, 16, 25, 36], [0, 5 / 3, 6, 11, 18, 77 / 3, 36]),
    ],
)
def test_smoothing_every_boundary_case(xs, expected):
    out = metrics.smooth_translations(_x(xs))
    assert out[:, 0] == pytest.approx(expected)
    assert np.all(out[:, 1:] == 0)
    assert out[0, 0] == xs[0], "the start pose stays where it was"


def test_rot6d_is_column_major_first_two_columns():
    r = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # +90 deg about z
    assert metrics.rot6d(r[None])[0] == pytest.approx([0, 1, 0, -1, 0, 0])
    q = np.array([[0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]])
    assert quaternion_xyzw_to_matrix(q)[0] == pytest.approx(r)
    assert metrics.rot6d(quaternion_xyzw_to_matrix([[0, 0, 0, 1]]))[0] == pytest.approx([1, 0, 0, 0, 1, 0])


def test_states_and_actions():
    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0]], dtype=float)
    r6 = np.tile([1.0, 0, 0, 0, 1, 0], (3, 1))
    r6[2] = [0, 1, 0, -1, 0, 0]
    state = metrics.states(positions, r6)
    assert state.shape == (3, 9) and state[2] == pytest.approx([1, 2, 0, 0, 1, 0, -1, 0, 0])
    action = metrics.actions(state)
    assert action[0] == pytest.approx([1, 0, 0, 0, 0, 0, 0, 0, 0])
    assert action[1] == pytest.approx([0, 2, 0, -1, 1, 0, -1, -1, 0])
    assert np.all(action[2] == 0), "the last frame holds still"
    assert metrics.actions(state[:1]).tolist() == [[0.0] * 9]
