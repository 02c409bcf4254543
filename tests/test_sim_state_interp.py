"""The IMU window's kernel against numpy: np.interp per column and rotation_world_from_body per sample, to the bit."""

import numpy as np

from faithpilot.sim.state_interp import states_at
from faithpilot.sim.vehicle import VEHICLE_STATE_DTYPE, rotation_world_from_body


def _random_states(rng, n):
    states = np.zeros(n, dtype=VEHICLE_STATE_DTYPE)
    states["t_us"] = np.cumsum(rng.integers(1, 3000, n))  # uneven steps, like a shortened last step
    for name in VEHICLE_STATE_DTYPE.names[1:]:
        states[name] = rng.normal(0.0, 2.0, n)
    return states


def test_states_at_equals_np_interp_and_the_rotation_to_the_bit():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7):
        states = _random_states(rng, n)
        t_st = states["t_us"]
        # Samples before, between, exactly on and after the states.
        t_us = np.sort(np.concatenate([rng.integers(t_st[0] - 500, t_st[-1] + 500, 40), t_st]))
        yaw = np.unwrap(states["yaw_rad"])
        rot, omega, f_body = states_at(t_us, states, yaw)

        def col(name, values=None):
            return np.interp(t_us, t_st.astype(np.float64), states[name] if values is None else values)

        want_rot = np.stack([rotation_world_from_body(r, p, y)
                             for r, p, y in zip(col("roll_rad"), col("pitch_rad"), col("yaw_rad", yaw))])
        want_omega = np.column_stack([col("p_radps"), col("q_radps"), col("r_radps")])
        want_f = np.column_stack([col("fx_mps2"), col("fy_mps2"), col("fz_mps2")])
        assert rot.tobytes() == want_rot.tobytes()
        assert omega.tobytes() == want_omega.tobytes()
        assert f_body.tobytes() == want_f.tobytes()


def test_states_at_no_samples():
    rng = np.random.default_rng(4)
    rot, omega, f_body = states_at(np.zeros(0, np.int64), _random_states(rng, 3), np.zeros(3))
    assert rot.shape == (0, 3, 3) and omega.shape == (0, 3) and f_body.shape == (0, 3)
