"""The spatially partitioned pose keys never hide a pose the network model would admit."""

import math

import numpy as np
from hypothesis import given, settings, strategies as st

from swarm_emulator.netmodel import session
from swarm_emulator.netmodel.spatial import MAX_CELLS, CellGrid

coord = st.floats(-0.01, 1.01, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(rng=st.floats(0.02, 1.5), c=st.tuples(coord, coord), angle=st.floats(0, 2 * math.pi),
       drift=st.floats(0, 0.999), reach=st.floats(0, 1), turn=st.floats(0, 2 * math.pi))
def test_every_sender_in_range_is_in_a_subscribed_cell(rng, c, angle, drift, reach, turn):
    """A receiver subscribed around c and since moved up to margin / 2 from it still has the
    cell of every sender within range of where it is now."""
    grid = CellGrid(rng)
    p = (c[0] + drift * grid.margin / 2 * math.cos(angle), c[1] + drift * grid.margin / 2 * math.sin(angle))
    assert not grid.moved_out(c, p)
    q = (p[0] + reach * rng * math.cos(turn), p[1] + reach * rng * math.sin(turn))
    assert grid.cell(q) in grid.cells_near(c)


def test_cells_are_at_most_half_the_range_and_hug_the_disc():
    grid = CellGrid(0.3)
    assert grid.side <= 0.15 and grid.partitioned
    near = grid.cells_near((0.5, 0.5))
    # the subscribed area: the disc of radius range + margin, plus at most a cell's rim
    area = len(near) * grid.side ** 2
    r = grid.range + grid.margin
    assert math.pi * r ** 2 <= area <= math.pi * (r + math.sqrt(2) * grid.side) ** 2
    assert len(near) < grid.m ** 2  # so a robot inside Q receives less than everything
    assert len(CellGrid(0.2).cells_near((0.05, 0.05))) < 0.2 * CellGrid(0.2).m ** 2  # a corner


def test_without_a_range_there_is_one_cell_and_tiny_ranges_are_capped():
    grid = CellGrid(None)
    assert not grid.partitioned and grid.cell((0.7, 0.2)) == (0, 0) and grid.cells_near((0.5, 0.5)) == {(0, 0)}
    # subscribed once to every pose, a robot never needs to subscribe again
    assert grid.moved_out(None, (0.5, 0.5)) and not grid.moved_out((0.5, 0.5), (0.9, 0.1))
    assert CellGrid(1e-4).m == MAX_CELLS
    assert CellGrid(3.0).m == 1  # a range that spans Q needs no partition


def test_points_just_outside_q_belong_to_the_nearest_cell():
    grid = CellGrid(0.3)
    assert grid.cell((-1e-9, 1.0)) == (0, grid.m - 1) and grid.cell((1.0 + 1e-9, 0.0)) == (grid.m - 1, 0)


def test_pose_keys_carry_the_cell_and_end_in_the_robot_id():
    keys = session.Keys("r1")
    assert keys.pose(3, (2, 5)) == "swarm/r1/pose/2_5/3" and session.key_id(keys.pose(3, (2, 5))) == 3
    assert keys.pose_cell((2, 5)) == "swarm/r1/pose/2_5/*" and keys.pose_all == "swarm/r1/pose/*/*"
    assert np.all([session.key_id(keys.pose(i)) == i for i in range(5)])

