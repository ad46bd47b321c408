"""Shared argument checks for the numerical core.

Every public entry point of the core validates its inputs with these helpers so that a bad
argument fails early with a message naming the argument, the offending index and what was
expected, instead of turning into NaN further down.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable
from typing import Any

import numpy as np

__all__ = [
    "as_finite_array",
    "as_index_array",
    "check_positive",
    "check_unknown_kwargs",
]


def as_finite_array(
    value: Any,
    name: str,
    *,
    ndim: int | None = None,
    last_dim: int | tuple[int, ...] | None = None,
    dtype: type = np.float64,
) -> np.ndarray:
    """Convert ``value`` to a float array and check its shape and finiteness.

    Parameters
    ----------
    value
        Anything ``np.asarray`` accepts.
    name
        Argument name used in error messages.
    ndim
        Required number of dimensions, or None for any.
    last_dim
        Required size (or allowed sizes) of the last axis, or None for any.
    dtype
        Target dtype (float64 by default).

    Returns
    -------
    numpy.ndarray
        A new or existing array of ``dtype``.

    Raises
    ------
    TypeError
        If ``value`` cannot be converted to a numeric array.
    ValueError
        If the shape is wrong or an entry is NaN or infinite (the first bad index is named).
    """
    try:
        array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if ndim is not None and array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {array.shape}")
    if last_dim is not None:
        allowed = (last_dim,) if isinstance(last_dim, int) else tuple(last_dim)
        if array.ndim == 0 or array.shape[-1] not in allowed:
            raise ValueError(
                f"{name} must have last dimension in {allowed}, got shape {array.shape}"
            )
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise ValueError(
            f"{name} must be finite; entry {tuple(int(b) for b in bad)} is {array[tuple(bad)]}"
        )
    return array


def as_index_array(values: Iterable[int] | np.ndarray, name: str, size: int) -> np.ndarray:
    """Convert ``values`` to a sorted array of distinct indices in ``[0, size)``.

    Raises
    ------
    TypeError
        If an entry is not an integer.
    ValueError
        If an index is out of range or repeated (the index is named).
    """
    raw = list(np.asarray(values).ravel()) if not isinstance(values, np.ndarray) else list(values)
    out = []
    for position, item in enumerate(raw):
        if isinstance(item, bool | np.bool_) or not isinstance(item, int | np.integer):
            raise TypeError(f"{name}[{position}] must be an integer index, got {item!r}")
        index = int(item)
        if not 0 <= index < size:
            raise ValueError(f"{name}[{position}] = {index} is out of range [0, {size})")
        out.append(index)
    array = np.asarray(out, dtype=np.int64)
    unique, counts = np.unique(array, return_counts=True)
    if np.any(counts > 1):
        raise ValueError(f"{name} repeats index {int(unique[counts > 1][0])}")
    return unique


def check_positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float after checking it is a finite, positive number.

    Raises
    ------
    ValueError
        If the value is not a real number (a string or a bool is refused, not parsed), is
        NaN, infinite, negative, or zero when ``allow_zero`` is False.
    """
    if isinstance(value, str | bytes | bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    number = float(value)
    if not np.isfinite(number) or number < 0 or (number == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return number


def check_unknown_kwargs(kwargs: dict[str, Any], allowed: Iterable[str], where: str) -> None:
    """Raise TypeError if ``kwargs`` holds keys outside ``allowed``, listing the allowed ones."""
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise TypeError(
            f"{where} got unexpected keyword argument(s) {unknown}; allowed: {sorted(allowed)}"
        )
