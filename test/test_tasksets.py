"""Task sets: the default trips from the compile configuration, seeded random tasks."""

import numpy as np
import pytest

from cell_tables.config import load_compile_config
from cell_tables.errors import ConfigError
from cell_tables.tasksets import (DEFAULT_SEED, default_position_range, default_trips,
                                  random_tasks)

from conftest import DEFAULT_CONFIG


def test_default_trips_are_the_32_both_ways():
    config = load_compile_config(DEFAULT_CONFIG)
    trips = default_trips(config)
    assert len(trips) == 32
    pairs = {(t.start_rad, t.target_rad) for t in trips}
    assert len(pairs) == 32
    for a in config.starts_rad:
        for b in config.targets_rad:
            assert (a, b) in pairs and (b, a) in pairs
    assert trips.position_range_rad == default_position_range(config) == (-1.2, 1.2)
    assert all(t.start_state[1] == 0.0 and t.target_state[1] == 0.0 for t in trips)


@pytest.mark.parametrize("seed", [DEFAULT_SEED, 7])
def test_random_tasks_are_seeded_and_in_range(seed):
    first = random_tasks(150, seed, position_range_rad=(-1.2, 1.2), min_move_rad=0.1)
    again = random_tasks(150, seed, position_range_rad=(-1.2, 1.2), min_move_rad=0.1)
    assert first == again                                  # bit for bit
    assert len(first) == 150 and first.seed == seed
    starts, targets = first.starts_rad, first.targets_rad
    assert np.all((starts >= -1.2) & (starts <= 1.2) & (targets >= -1.2) & (targets <= 1.2))
    assert np.all(np.abs(targets - starts) >= 0.1)
    # Both directions and most of the range occur (not a degenerate draw).
    assert (targets > starts).sum() > 40 and (targets < starts).sum() > 40
    assert starts.min() < -1.0 and starts.max() > 1.0


def test_other_seed_other_tasks():
    assert random_tasks(10, 1).tasks != random_tasks(10, 2).tasks


def test_random_tasks_misuse_raises():
    with pytest.raises(ConfigError):
        random_tasks(5, 0, position_range_rad=(1.0, -1.0))
    with pytest.raises(ConfigError):
        random_tasks(5, 0, position_range_rad=(0.0, 0.05), min_move_rad=0.1)
