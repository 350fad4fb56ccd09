"""The one error type and the one set of validators of every input file: model files, gains, scenarios, limits.

Every problem is a :class:`SpecError` whose message names the file, the
dotted field and the offending value, and says what is allowed:
``"<file>: field 'gains.xy.kp' = 'ten': expected a number"``.
:class:`~amv_codegen.spec.model.ModelFileError` and
:class:`~amv_codegen.spec.config.ConfigError` are its two kinds (they differ
only in the placeholder used when the values did not come from a file);
catch :class:`SpecError` for both.
"""

from __future__ import annotations

import math
from pathlib import Path
from dataclasses import fields
from typing import Any, Iterable, Mapping

__all__ = ["SpecError", "ConfigError", "Checks", "is_number", "number", "vector", "string", "table", "check_keys",
           "per_joint", "dataclass_values", "validate_fields", "build", "section_from_dict"]


class SpecError(ValueError):
    """An input value is invalid; the message names file, field and value.

    Attributes
    ----------
    path : str
        The file (a placeholder such as ``"<config>"`` when the values did not come from a file).
    field : str
        Dotted field name, e.g. ``"gains.xy.kp"``.
    value : object
        The offending value.
    problem : str
        What is wrong, with the allowed keys or values where that helps.
    """

    #: what ``path`` says when the values did not come from a file
    placeholder = "<input>"

    def __init__(self, path: str | Path | None, field_name: str, value: Any, problem: str):
        self.path = str(path) if path is not None else self.placeholder
        self.field = field_name
        self.value = value
        self.problem = problem
        super().__init__(f"{_printable(self.path)}: field '{_printable(field_name)}' = {_shown(value)}: {problem}")


#: Longest value text in a message; a longer one keeps its start and end (a 2-million-element list
#: must not make a 10 MB line).
MAX_VALUE_CHARS = 200


def _printable(text: str) -> str:
    """``text`` on one line: control characters (a key with a newline) written as escapes."""
    text = str(text)
    return text if text.isprintable() else text.encode("unicode_escape").decode("ascii")


def _plain(value):
    """numpy scalars and arrays (also inside a short list or tuple) as Python numbers: ``nan``, not ``np.float64(nan)``."""
    if isinstance(value, (list, tuple)) and len(value) <= 10_000:
        return type(value)(_plain(v) for v in value)
    if type(value).__module__ == "numpy" and hasattr(value, "tolist"):
        return value.tolist()
    return value


def _shown(value) -> str:
    """``repr(value)`` on one line and at most about :data:`MAX_VALUE_CHARS` characters."""
    text = _printable(repr(_plain(value)))
    if len(text) <= MAX_VALUE_CHARS:
        return text
    return f"{text[:MAX_VALUE_CHARS - 40]} ... [{len(text)} characters] ... {text[-20:]}"


def is_number(v) -> bool:
    """A real number of a TOML document or an API call (bool excluded)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def number(error: type[SpecError], src, name: str, v, *, positive: bool = False, nonneg: bool = False) -> float:
    """``v`` as a finite float (``> 0`` with ``positive``, ``>= 0`` with ``nonneg``); ``error`` otherwise."""
    if not is_number(v):
        raise error(src, name, v, "expected a number")
    x = float(v)
    if not math.isfinite(x):
        raise error(src, name, v, "must be finite")
    if positive and x <= 0.0:
        raise error(src, name, v, "must be > 0")
    if nonneg and x < 0.0:
        raise error(src, name, v, "must be >= 0")
    return x


def vector(error: type[SpecError], src, name: str, v, n: int | None = None, **kw) -> tuple[float, ...]:
    """``v`` (a list, tuple or numpy array) as a tuple of ``n`` numbers (any length when ``n`` is None)."""
    if isinstance(v, tuple):
        v = list(v)
    if hasattr(v, "tolist") and not isinstance(v, list):  # numpy arrays
        v = v.tolist()
    if not isinstance(v, list) or (n is not None and len(v) != n):
        raise error(src, name, v, "expected a list of numbers" if n is None else f"expected a list of {n} numbers")
    return tuple(number(error, src, f"{name}[{i}]", x, **kw) for i, x in enumerate(v))


def string(error: type[SpecError], src, name: str, v) -> str:
    """``v`` as a non-empty string."""
    if not isinstance(v, str) or not v.strip():
        raise error(src, name, v, "expected a non-empty string")
    return v


def table(error: type[SpecError], src, name: str, v) -> Mapping:
    """``v`` as a table (a mapping)."""
    if not isinstance(v, Mapping):
        raise error(src, name, v, "expected a table")
    return v


def check_keys(error: type[SpecError], src, prefix: str, data: Mapping, allowed: Iterable[str],
               required: Iterable[str] = ()) -> None:
    """Every key of ``data`` is ``allowed`` (listed in their order, sorted if a set) and ``required`` ones are present."""
    allowed = sorted(allowed) if isinstance(allowed, (set, frozenset)) else list(allowed)
    for k in data:
        if k not in allowed:
            raise error(src, f"{prefix}.{k}" if prefix else k, data[k], f"unknown key (allowed: {', '.join(allowed)})")
    for k in required:
        if k not in data:
            raise error(src, f"{prefix}.{k}" if prefix else k, None, "missing required key")


class Checks:
    """The validators above bound to one error kind (``Checks(ConfigError).number(src, name, v)``)."""

    def __init__(self, error: type[SpecError]):
        self.error = error

    def number(self, src, name, v, *, positive=False, nonneg=False) -> float:
        return number(self.error, src, name, v, positive=positive, nonneg=nonneg)

    def vector(self, src, name, v, n, **kw) -> tuple[float, ...]:
        return vector(self.error, src, name, v, n, **kw)

    def vector_any(self, src, name, v, **kw) -> tuple[float, ...]:
        """A list of any length >= 0 (checked against the model later)."""
        return vector(self.error, src, name, v, None, **kw)

    def number_or_vector(self, src, name, v, **kw):
        """A number (the same for every joint or axis) or a list of numbers."""
        return self.number(src, name, v, **kw) if is_number(v) else self.vector_any(src, name, v, **kw)

    def string(self, src, name, v) -> str:
        return string(self.error, src, name, v)

    def table(self, src, name, v) -> Mapping:
        return table(self.error, src, name, v)

    def keys(self, src, prefix, data, allowed, required=()) -> None:
        check_keys(self.error, src, prefix, data, allowed, required)


# --------------------------------------------------------------------------- configuration sections


class ConfigError(SpecError):
    """A configuration value is invalid; the message names file, field and value (a :class:`SpecError`).

    Attributes as :class:`SpecError`; ``path`` is ``"<config>"`` when the values did not come from a file.
    """

    placeholder = "<config>"


def per_joint(value, n: int, name: str):
    """A number or one value per joint as an array of shape (n,); ValueError naming ``name`` otherwise."""
    import numpy as np

    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected a number or {n} values (one per joint), got {arr.tolist()}")
    return arr.copy()


#: the validators of the configuration sections (gains, scenario, limits, options)
check = Checks(ConfigError)


def dataclass_values(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def validate_fields(obj, prefix, check) -> None:
    """Check (and normalise, e.g. list -> tuple) every field of a frozen dataclass."""
    for f in fields(obj):
        object.__setattr__(obj, f.name, check(None, f"{prefix}.{f.name}", getattr(obj, f.name)))


def section_from_dict(cls, section: str, data: Mapping, *, source, base):
    """A section dataclass (``cls``) from its table: known keys only, the rest taken from ``base``.

    The one reader of the flat configuration sections (``[scenario]``, ``[limits]``, ``[controller]``):
    the table is checked, unknown keys are refused naming the allowed ones, and the values are
    validated by the dataclass, with errors naming ``source``.
    """
    data = check.table(source, section, data)
    check.keys(source, section, data, [f.name for f in fields(cls)])
    vals = dataclass_values(base)
    vals.update(data)
    return build(cls, vals, source)


def build(cls, vals: dict, source):
    """``cls(**vals)`` with a ConfigError re-labelled with the file name."""
    try:
        return cls(**vals)
    except ConfigError as exc:
        raise ConfigError(source, exc.field, exc.value, exc.problem) from None
