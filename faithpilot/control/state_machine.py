"""The flight modes and their transitions, as a table.

Every legal (mode, event) pair is listed in `TRANSITIONS`; anything else is a bug in the caller and raises
`InvalidTransition`. Guards (is the avoidance interval over? is the failsafe clear?) live in the flight core, which
only fires an event once its guard holds; this module only knows which mode follows which.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import structlog

log = structlog.get_logger()


class Mode(str, Enum):
    MANUAL = "MANUAL"  # the pilot flies; faithpilot only watches
    CRUISE = "CRUISE"  # level, forward pitch, yaw and altitude hold
    AVOID = "AVOID"  # roll toward the free side
    RECOVER = "RECOVER"  # level again; no new avoidance
    FAILSAFE = "FAILSAFE"  # descending or released because an input failed; left only through the pilot


class Event(str, Enum):
    PILOT_TAKES = "pilot_takes"  # override switch to pilot, disarmed, or no telemetry
    PILOT_GIVES = "pilot_gives"  # override switch to faithpilot while armed and healthy
    COLLISION = "collision"  # the pipeline decided to avoid (and the interval guard passed)
    AVOID_DONE = "avoid_done"
    RECOVER_DONE = "recover_done"
    FAILSAFE = "failsafe"  # descend or release (also descend escalating to release)


_FLYING = (Mode.CRUISE, Mode.AVOID, Mode.RECOVER)

TRANSITIONS: dict[tuple[Mode, Event], Mode] = {
    (Mode.MANUAL, Event.PILOT_GIVES): Mode.CRUISE,
    (Mode.CRUISE, Event.COLLISION): Mode.AVOID,
    (Mode.AVOID, Event.AVOID_DONE): Mode.RECOVER,
    (Mode.RECOVER, Event.RECOVER_DONE): Mode.CRUISE,
    **{(mode, Event.PILOT_TAKES): Mode.MANUAL for mode in (*_FLYING, Mode.FAILSAFE)},
    **{(mode, Event.FAILSAFE): Mode.FAILSAFE for mode in (*_FLYING, Mode.FAILSAFE)},
}


class InvalidTransition(RuntimeError):
    """An event that the current mode does not accept: the flight core fired it without its guard."""


@dataclass(frozen=True)
class Transition:
    t_us: int
    source: Mode
    event: Event
    target: Mode
    cause: str


def next_mode(mode: Mode, event: Event) -> Mode:
    try:
        return TRANSITIONS[(mode, event)]
    except KeyError:
        raise InvalidTransition(f"event {event.value!r} is not allowed in mode {mode.value}") from None


@dataclass
class StateMachine:
    mode: Mode = Mode.MANUAL
    entered_us: int = 0
    history: list[Transition] = field(default_factory=list)

    def fire(self, event: Event, now_us: int, cause: str) -> Transition:
        target = next_mode(self.mode, event)
        transition = Transition(now_us, self.mode, event, target, cause)
        self.history.append(transition)
        log.info("transition", source=self.mode.value, target=target.value, trigger=event.value, cause=cause, t_us=now_us)
        self.mode = target
        self.entered_us = now_us
        return transition

    def time_in_mode_us(self, now_us: int) -> int:
        return now_us - self.entered_us
