"""Option helpers shared by the command modules."""
from __future__ import annotations

import re

from ..core.errors import InputError

COMMANDS: list = []  # this module adds no command


def parse_size(value: str) -> tuple[int, int]:
    """'800x600' -> (800, 600); anything else is a usage error."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", value or "")
    if not m or int(m[1]) < 1 or int(m[2]) < 1:
        raise InputError(f"--size: expected WIDTHxHEIGHT with positive numbers, got {value!r}")
    return int(m[1]), int(m[2])
