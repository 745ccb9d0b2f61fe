"""The integer ranges of FMI 2.0 and 3.0 types (orchestrator/fmi_types.py), by hand."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.fmi_types import KINDS, float_range_problem, integer_range, integer_range_problem


@pytest.mark.parametrize(
    ("type_name", "version", "low", "high"),
    [
        ("Integer", "2.0", -2147483648, 2147483647),
        ("Enumeration", "2.0", -2147483648, 2147483647),  # an fmi2Integer
        ("Enumeration", "3.0", -9223372036854775808, 9223372036854775807),  # an fmi3Int64
        ("Int8", "3.0", -128, 127),
        ("UInt8", "3.0", 0, 255),
        ("Int16", "3.0", -32768, 32767),
        ("UInt16", "3.0", 0, 65535),
        ("Int32", "3.0", -2147483648, 2147483647),
        ("UInt32", "3.0", 0, 4294967295),
        ("Int64", "3.0", -9223372036854775808, 9223372036854775807),
        ("UInt64", "3.0", 0, 18446744073709551615),
    ],
)
def test_each_integer_type_holds_exactly_its_c_range(type_name, version, low, high) -> None:
    assert integer_range(type_name, version) == (low, high)
    assert KINDS[type_name] == "Integer"
    for inside in (low, high):
        assert integer_range_problem(inside, type_name, version) is None
    for outside in (low - 1, high + 1):
        problem = integer_range_problem(outside, type_name, version)
        assert problem is not None and f"{low} ... {high}" in problem


def test_messages_name_the_c_type_and_its_bits() -> None:
    assert integer_range_problem(128, "Int8", "3.0") == (
        "128 does not fit an fmi3Int8 (8 bits: -128 ... 127)"
    )
    assert integer_range_problem(2**31, "Integer") == (
        "2147483648 does not fit an fmi2Integer (32 bits: -2147483648 ... 2147483647)"
    )
    assert "fmi3Int64 (64 bits" in integer_range_problem(2**63, "Enumeration", "3.0")


def test_kinds_of_the_fmi3_types() -> None:
    assert [KINDS[t] for t in ("Float64", "Float32", "Boolean", "String", "Binary")] == [
        "Real", "Real", "Boolean", "String", "String"
    ]  # fmt: skip
    assert "Clock" not in KINDS


def test_a_float32_holds_up_to_its_largest_finite_value() -> None:
    largest = float(np.finfo(np.float32).max)
    assert float_range_problem(largest, "Float32") is None
    assert float_range_problem(-largest, "Float32") is None
    assert float_range_problem(float("inf"), "Float32") is None  # infinite stays infinite
    assert float_range_problem(1e39, "Float64") is None
    assert float_range_problem(1e39, "Float32") == (
        "1e+39 does not fit an fmi3Float32 (largest finite value 3.40282347e+38)"
    )
    with np.errstate(over="ignore"):
        assert np.isinf(np.float32(1e39))  # what the FMU would have got
