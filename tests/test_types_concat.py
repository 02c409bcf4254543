"""concat_records: numpy's concatenation of structured arrays, byte for byte, without its per-field slow path."""

import numpy as np
import pytest

from faithpilot.sim.vehicle import VEHICLE_STATE_DTYPE
from faithpilot.types import EVENT_DTYPE, concat_records


@pytest.mark.parametrize("dtype", [EVENT_DTYPE, VEHICLE_STATE_DTYPE])
def test_concat_records_is_np_concatenate_to_the_byte(dtype):
    rng = np.random.default_rng(0)
    parts = []
    for n in (3, 0, 1, 7):
        part = np.zeros(2 * n, dtype)
        for name in dtype.names:
            part[name] = rng.integers(-100, 100, 2 * n).astype(dtype[name])
        parts.append(part[::2])  # a strided view, as a field of a window slice can be
    joined = concat_records(parts, dtype)
    assert joined.dtype == dtype
    assert joined.tobytes() == np.concatenate(parts).tobytes()


def test_concat_records_of_nothing_and_of_a_wrong_dtype():
    assert concat_records([], EVENT_DTYPE).dtype == EVENT_DTYPE and concat_records([], EVENT_DTYPE).size == 0
    with pytest.raises(TypeError, match="expected"):
        concat_records([np.zeros(2, EVENT_DTYPE), np.zeros(2, VEHICLE_STATE_DTYPE)], EVENT_DTYPE)
