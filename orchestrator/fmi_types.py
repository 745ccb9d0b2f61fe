"""The variable types of FMI 2.0 and FMI 3.0 as the master handles them.

The master moves four kinds of values (`KINDS`): Real (the hot path: fmi2Real, fmi3Float64,
fmi3Float32), Integer (fmi2Integer, the eight fmi3 integer types and both versions'
Enumerations), Boolean and String (an FMI 3 Binary travels as the hex text of its bytes,
connected only to another Binary). Each slave adapter converts a kind's Python values to its
FMI version's C types, so the master's stepping code never sees a version.

An integer type's range is what its C type holds (`integer_range`); a value outside it is
refused with `integer_range_problem` before ctypes could wrap it silently. An FMI 2.0
Enumeration is an fmi2Integer (32 bits), an FMI 3.0 Enumeration an fmi3Int64.
"""

from __future__ import annotations

KINDS = {
    "Real": "Real",
    "Integer": "Integer",
    "Enumeration": "Integer",
    "Boolean": "Boolean",
    "String": "String",
    "Float64": "Real",
    "Float32": "Real",
    "Int8": "Integer",
    "UInt8": "Integer",
    "Int16": "Integer",
    "UInt16": "Integer",
    "Int32": "Integer",
    "UInt32": "Integer",
    "Int64": "Integer",
    "UInt64": "Integer",
    "Binary": "String",
}
"""FMI type name (either version) -> the kind of value the master moves."""

UNSUPPORTED = ("Clock",)
"""FMI 3.0 types the master refuses (a Clock needs Scheduled Execution or clocked CS)."""

INTEGER_RANGE = (-(2**31), 2**31 - 1)
"""fmi2Integer is a C int (32 bits): what an FMI 2.0 Integer or Enumeration can hold."""

EXACT_INTEGERS = 2.0**53
"""Every integer up to this magnitude is exact in a float64 (an input table's values, the
result's matrix): an FMI 3 Int64/UInt64 beyond it is not."""

FLOAT32_MAX = 3.4028234663852886e38
"""The largest finite fmi3Float32: a larger value would become infinite in the FMU."""

_BITS = {"Int8": 8, "Int16": 16, "Int32": 32, "Int64": 64, "Enumeration": 64}


def integer_range(type_name: str = "Integer", fmi_version: str = "2.0") -> tuple[int, int]:
    """The values an integer variable of `type_name` can hold, in FMI `fmi_version`."""
    if type_name in ("Integer", "Enumeration") and not fmi_version.startswith("3"):
        return INTEGER_RANGE
    if type_name.startswith("UInt"):
        return 0, 2 ** int(type_name.removeprefix("UInt")) - 1
    bits = _BITS[type_name]
    return -(2 ** (bits - 1)), 2 ** (bits - 1) - 1


def type_label(type_name: str, fmi_version: str) -> str:
    """The C type a value must fit, for messages: fmi2Integer, fmi3Int8, ..."""
    if not fmi_version.startswith("3"):
        return "fmi2Integer"
    return "fmi3Int64" if type_name == "Enumeration" else f"fmi3{type_name}"


def integer_range_problem(
    value: int | float, type_name: str = "Integer", fmi_version: str = "2.0"
) -> str | None:
    """Why `value` does not fit an integer variable of `type_name`, or None."""
    low, high = integer_range(type_name, fmi_version)
    if low <= value <= high:
        return None
    bits = (high - low).bit_length()
    label = type_label(type_name, fmi_version)
    return f"{value!r} does not fit an {label} ({bits} bits: {low} ... {high})"


def float_range_problem(value: float, type_name: str) -> str | None:
    """Why a finite `value` does not fit a Float32 variable (it would become inf), or None."""
    if type_name == "Float32" and abs(value) > FLOAT32_MAX and abs(value) != float("inf"):
        return f"{value!r} does not fit an fmi3Float32 (largest finite value {FLOAT32_MAX:.9g})"
    return None
