"""msbs.params.number: the one reader of a resolved numeric value held as `object`."""

from __future__ import annotations

import numpy as np
import pytest

from msbs.params import ParamError, number


@pytest.mark.parametrize("value", [3, 2.5, np.float64(0.25), np.int64(7), np.float32(0.5), -1e-9])
def test_a_number_comes_back_as_a_float(value: object) -> None:
    out = number(value, "k_p")
    assert isinstance(out, float)
    assert out == float(value)  # type: ignore[arg-type]


@pytest.mark.parametrize("value", ["0.5", None, True, np.bool_(True), [1.0]])
def test_anything_else_is_refused_by_name(value: object) -> None:
    with pytest.raises(ParamError, match=r"u_max: expected a number, got"):
        number(value, "u_max")


def test_without_a_name_the_value_is_still_named() -> None:
    with pytest.raises(ParamError, match=r"^expected a number, got None$"):
        number(None)
