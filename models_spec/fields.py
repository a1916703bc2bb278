"""Typed access to the fields of a JSON dict that fails with ``<source>: <field>: <problem>`` (stdlib only)."""

from __future__ import annotations

import math
from typing import Any


class SpecError(ValueError):
    """An invalid spec; the message names the file and the field (``spec.json: diffusion.T: ...``)."""


class FieldReader:
    """Typed field access that fails with ``<source>: <field>: <problem>``."""

    _MISSING = object()

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, problem: str) -> None:
        raise SpecError(f"{self.source}: {field or '(top level)'}: {problem}")

    def get(self, obj: dict, field: str, key: str | None = None, required: bool = True) -> Any:
        value = obj.get(key or field.rsplit(".", 1)[-1], self._MISSING)
        if value is self._MISSING:
            if required:
                self.fail(field, "missing")
            return None
        return value

    def section(self, obj: dict, field: str) -> dict:
        value = self.get(obj, field)
        if not isinstance(value, dict):
            self.fail(field, "expected an object")
        return value

    def integer(self, obj: dict, field: str, key: str | None = None, minimum: int | None = None,
                maximum: int | None = None) -> int:
        value = self.get(obj, field, key)
        if not isinstance(value, int) or isinstance(value, bool):
            self.fail(field, f"expected an integer, got {value!r}")
        if minimum is not None and value < minimum:
            self.fail(field, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            self.fail(field, f"must be <= {maximum}, got {value}")
        return value

    def number(self, obj: dict, field: str, key: str | None = None, positive: bool = False,
               minimum: float | None = None) -> float:
        value = self.get(obj, field, key)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            self.fail(field, f"expected a finite number, got {value!r}")
        if positive and value <= 0:
            self.fail(field, f"must be > 0, got {value}")
        if minimum is not None and value < minimum:
            self.fail(field, f"must be >= {minimum}, got {value}")
        return float(value)

    def boolean(self, obj: dict, field: str, default: bool) -> bool:
        value = self.get(obj, field, required=False)
        if value is None:
            return default
        if not isinstance(value, bool):
            self.fail(field, f"expected true or false, got {value!r}")
        return value

    def string(self, obj: dict, field: str) -> str:
        value = self.get(obj, field)
        if not isinstance(value, str) or not value:
            self.fail(field, f"expected a non-empty string, got {value!r}")
        return value

    def choice(self, obj: dict, field: str, allowed: tuple[str, ...]) -> str:
        value = self.string(obj, field)
        if value not in allowed:
            self.fail(field, f"expected one of {', '.join(allowed)}, got {value!r}")
        return value

    def names(self, obj: dict, field: str) -> tuple[str, ...]:
        value = self.get(obj, field)
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            self.fail(field, "expected a list of names")
        if len(set(value)) != len(value):
            self.fail(field, f"duplicate names in {value}")
        return tuple(value)
