"""The mode table: every legal pair, every illegal pair, and the stick mapping."""

import itertools

import pytest

from faithpilot.control.commands import angle_to_stick_us, stick_to_angle_deg, wrap_pi
from faithpilot.control.state_machine import TRANSITIONS, Event, InvalidTransition, Mode, StateMachine, next_mode

M, E = Mode, Event
EXPECTED = {
    (M.MANUAL, E.PILOT_GIVES): M.CRUISE,
    (M.CRUISE, E.COLLISION): M.AVOID,
    (M.AVOID, E.AVOID_DONE): M.RECOVER,
    (M.RECOVER, E.RECOVER_DONE): M.CRUISE,
    (M.CRUISE, E.PILOT_TAKES): M.MANUAL,
    (M.AVOID, E.PILOT_TAKES): M.MANUAL,
    (M.RECOVER, E.PILOT_TAKES): M.MANUAL,
    (M.FAILSAFE, E.PILOT_TAKES): M.MANUAL,
    (M.CRUISE, E.FAILSAFE): M.FAILSAFE,
    (M.AVOID, E.FAILSAFE): M.FAILSAFE,
    (M.RECOVER, E.FAILSAFE): M.FAILSAFE,
    (M.FAILSAFE, E.FAILSAFE): M.FAILSAFE,
}


@pytest.mark.parametrize(("pair", "target"), sorted(EXPECTED.items(), key=str))
def test_legal_transitions(pair, target):
    assert next_mode(*pair) is target


ILLEGAL = sorted(set(itertools.product(Mode, Event)) - set(EXPECTED), key=str)


@pytest.mark.parametrize("pair", ILLEGAL)
def test_every_other_pair_raises(pair):
    with pytest.raises(InvalidTransition, match=pair[1].value):
        next_mode(*pair)


def test_table_is_exactly_the_expected_one():
    assert TRANSITIONS == EXPECTED
    # No way out of FAILSAFE except through the pilot, and a failsafe never starts from MANUAL.
    assert {target for (source, _), target in TRANSITIONS.items() if source is M.FAILSAFE} == {M.MANUAL, M.FAILSAFE}
    assert (M.MANUAL, E.FAILSAFE) not in TRANSITIONS


def test_machine_records_cause_and_time():
    machine = StateMachine()
    machine.fire(E.PILOT_GIVES, 1_000, "switch")
    machine.fire(E.COLLISION, 5_000, "roll right: test")
    assert machine.mode is M.AVOID
    assert machine.time_in_mode_us(7_000) == 2_000
    assert [(t.source, t.target, t.cause, t.t_us) for t in machine.history] == [
        (M.MANUAL, M.CRUISE, "switch", 1_000),
        (M.CRUISE, M.AVOID, "roll right: test", 5_000),
    ]
    with pytest.raises(InvalidTransition):
        machine.fire(E.COLLISION, 6_000, "again")
    assert machine.mode is M.AVOID  # a rejected event changes nothing


@pytest.mark.parametrize(
    ("angle_deg", "max_deg", "stick_us"),
    [(0, 30, 1500), (30, 30, 2000), (-30, 30, 1000), (15, 30, 1750), (-6, 30, 1400), (20, 30, 1833), (45, 30, 2000), (-90, 30, 1000)],
)
def test_angle_mode_stick_mapping(angle_deg, max_deg, stick_us):
    assert angle_to_stick_us(angle_deg, max_deg) == stick_us


def test_stick_mapping_inverse_and_bad_input():
    assert stick_to_angle_deg(angle_to_stick_us(12.0, 30.0), 30.0) == pytest.approx(12.0, abs=30.0 / 1000)
    with pytest.raises(ValueError, match="max_angle_deg"):
        angle_to_stick_us(1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        angle_to_stick_us(float("nan"), 30.0)


def test_wrap_pi():
    assert wrap_pi(3.5) == pytest.approx(3.5 - 6.283185307179586)
    assert wrap_pi(-0.25) == pytest.approx(-0.25)
