"""Base class of every config section: unknown keys are errors, and values cannot change after loading.

Numbers are strict: an int setting takes only an integer, a float setting an integer or a float (`max_s = 10` is
10.0), never a string ("3") or a bool (true); NaN and infinities are refused. TOML and JSON arrays fill tuple
settings. Units are in the field names (`_us`, `_px`, `_m_per_s`, ...): `unit_of` reads them for the error messages.
"""

from typing import Literal, get_args, get_origin

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator
from pydantic_core import PydanticCustomError

#: Unit tokens of field-name suffixes, as printed.
UNITS = {
    "us": "µs", "ms": "ms", "s": "s", "s2": "s²", "m": "m", "px": "px", "px4": "px⁴", "hz": "Hz", "deg": "°",
    "rad": "rad", "mps": "m/s", "mps2": "m/s²", "radps": "rad/s", "dps": "°/s", "bytes": "bytes", "g": "g", "c": "°C",
}


def unit_of(name: str) -> str:
    """The unit a field name ends in ("" for none): `refractory_us` -> µs, `kp_us_per_m` -> µs/m, `ki_us_per_m_s`
    -> µs/(m·s), `kd_us_per_m_per_s` -> µs/(m/s), `drag_per_s` -> 1/s."""
    tokens = name.split("_")
    start = len(tokens)
    while start > 1 and (tokens[start - 1] in UNITS or tokens[start - 1] == "per"):
        start -= 1
    suffix = tokens[start:]
    if not suffix or suffix[-1] == "per":
        return ""
    groups: list[list[str]] = [[]]
    for token in suffix:
        if token == "per":
            groups.append([])
        else:
            groups[-1].append(UNITS[token])
    numerator, *denominators = ("·".join(g) for g in groups)
    if not denominators:
        return numerator
    denominator = "/".join(denominators)
    if len(denominators) > 1 or "·" in denominator:
        denominator = f"({denominator})"
    return f"{numerator or '1'}/{denominator}"

class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, strict=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _arrays_and_numeric_choices(cls, value, info: ValidationInfo):
        """Strict mode takes tuples only, but TOML and JSON have arrays; and it lets `true` pass for the choice 1."""
        annotation = cls.model_fields[info.field_name].annotation
        if get_origin(annotation) is tuple and isinstance(value, list):
            return tuple(value)
        choices = get_args(annotation) if get_origin(annotation) is Literal else ()
        if isinstance(value, bool) and choices and not any(isinstance(c, bool) for c in choices):
            raise PydanticCustomError("literal_error", "Input should be {expected}",
                                      {"expected": ", ".join(map(repr, choices[:-1])) + f" or {choices[-1]!r}"})
        return value
