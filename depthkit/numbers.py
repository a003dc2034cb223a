"""How a number a user types is spelled: ASCII decimal digits, the one rule of every option, `--set` value,
pipeline file (YAML or JSON) and parameter.

A whole number is `[+-]digits`; a number also takes a decimal point and an exponent (`1.5`, `.5`, `1e-3`,
`2.5E+2`). Spaces around it are ignored (YAML ignores them too). Python's `int()` / `float()` read more, and
silently: `1_000` as 1000, fullwidth `５` or Arabic-Indic `٣` as 5 and 3, `nan` and `inf`; YAML 1.1 reads `0x10`
as 16, `0b11` as 3 and `1_0` as 10. Those spellings are refused here (with advice, see `number_hint`), so a value
means the same typed on the command line, in a YAML file or in a JSON file.

>>> parse_number("+5", whole=True), parse_number(" 2.5e1 ", whole=False)
(5, 25.0)
>>> [is_decimal(t, whole=False) for t in ("0x10", "1_000", "\\uff15", "nan", "1e309", "0,5")]
[False, False, False, False, True, False]
"""
from __future__ import annotations

import re

WHOLE = re.compile(r"[+-]?[0-9]+")
NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
#: The spaces ignored around a number (ASCII only: `str.strip()` also drops U+3000 and other Unicode spaces).
SPACES = " \t"


def is_decimal(text: str, whole: bool) -> bool:
    """True when `text` is a whole number (`whole`) or a number in plain ASCII decimal notation."""
    bare = text.strip(SPACES)
    return (WHOLE if whole else NUMBER).fullmatch(bare) is not None


def parse_number(text: str, whole: bool) -> int | float | None:
    """`text` as an int (`whole`) or a float when it is spelled as `is_decimal` allows, else None.

    A float may overflow to ±inf (`1e309`): its range is for the caller to check. A whole number of more digits
    than Python converts (4300) is None too.
    """
    if not is_decimal(text, whole):
        return None
    bare = text.strip(SPACES)
    try:
        return int(bare, 10) if whole else float(bare)
    except ValueError:
        return None


def number_hint(value: str, whole: bool) -> str:
    """" (write a decimal point: 1.5)"-style advice for a number written another way (`1,5`, `1e3` for a whole
    number, `0x10`, `1_000`, `５`), or ""."""
    import contextlib
    import unicodedata

    text = value.strip()
    with contextlib.suppress(ValueError, OverflowError):
        if "," in text:
            return " (one whole number, without commas)" if whole else \
                f" (write a decimal point, not a comma: {float(text.replace(',', '.')):g})"
        if text.lower().lstrip("+-").startswith(("0x", "0o", "0b")):
            return f" (write it in decimal digits: {int(text, 0)})"
        if not text.isascii():
            ascii_text = "".join(str(unicodedata.decimal(c, c)) for c in text)
            if is_decimal(ascii_text, whole):
                return f" (write it in ASCII digits: {ascii_text})"
            return ""
        if "_" in text and is_decimal(text.replace("_", ""), whole):
            return f" (write it without '_': {text.replace('_', '')})"
        number = float(text)
        if whole and number.is_integer() and not is_decimal(text, whole):
            return f" (write it in plain digits: {int(number)})"
    return ""


def decimal_float(text: str) -> float:
    """`float(text)` for files read field by field (timestamps, calibration numbers): ValueError unless `text` is
    spelled as `is_decimal` allows (`1_00.5`, `٣` and `nan` raise where `float()` reads them), so a reader's own
    "expected …, got …" line names the field.

    >>> decimal_float("1305031102.175304"), decimal_float("9.786977e+02")
    (1305031102.175304, 978.6977)
    """
    number = parse_number(text, whole=False)
    if number is None:
        raise ValueError(f"not a decimal number: {text!r}")
    return float(number)
