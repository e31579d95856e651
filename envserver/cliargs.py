"""Argument types and the parser every `python -m envserver` command uses: a mistake in a flag is
one line that says what to give instead."""

from __future__ import annotations

import argparse
import json
import math


def json_map(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not JSON ({exc.msg}, column {exc.colno}); give an object, like '{{\"level\": 3}}'"
        ) from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("must be a JSON object, like '{\"image_shape\": [64, 64]}'")
    return value


def seconds(text: str) -> float:
    """A duration flag: finite and >= 0, as PROTOCOL.md §4 and §7 require of timeouts and ttl_s."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{text} s: give a finite number of seconds >= 0")
    return value


def _whole(text: str, least: int, hint: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"{value}: {hint}")
    return value


def positive(text: str) -> int:
    return _whole(text, 1, "give at least 1")


def count(text: str) -> int:
    return _whole(text, 0, "give 0 or more")


def seed(text: str) -> int:
    value = count(text)
    if value >= 2**64:
        raise argparse.ArgumentTypeError(f"{value}: seeds are unsigned 64-bit (PROTOCOL.md), below 2**64")
    return value


class Parser(argparse.ArgumentParser):
    """argparse with its error on one line: the usage block it prints first buries the line that matters."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `python -m {self.prog} --help`)\n")


def sizes_list(text: str) -> list[int]:
    """A comma-separated list of whole numbers >= 1 (batch sizes)."""
    return [positive(part) for part in text.split(",")]
