"""The robot description: one TOML file that every part of quadarm derives its numbers from.

This module only finds, reads and checks the file; each part parses its own table
(`leg` reads ``[leg]``). Errors name the file, the key and what is allowed.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.messages import check_namespace

DEFAULT_ROBOT = Path(__file__).resolve().parent / "robots" / "seed.toml"


class DescriptionError(ValueError):
    """The robot description (or a calibration file) is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class RobotFile:
    """A parsed robot description: its path (for relative file references) and its tables."""

    path: Path
    data: dict[str, Any]

    @property
    def namespace(self) -> str | None:
        """The robot's name on a shared bus (top-level ``namespace = "rex"``: its keys are
        rex/quadarm/...); None when the file gives none."""
        v = self.data.get("namespace")
        if v is None:
            return None
        try:
            return check_namespace(v)
        except ValueError as e:
            raise DescriptionError(f"{self.path}: {e}") from None

    def table(self, name: str) -> "Table":
        if name not in self.data or not isinstance(self.data[name], dict):
            raise DescriptionError(f"{self.path}: has no [{name}] table")
        return Table(self.data[name], f"{self.path}: [{name}]", self.path.parent)


def load(path: str | Path | None = None) -> RobotFile:
    """Read a robot description; ``None`` is the default that ships with quadarm."""
    p = Path(path) if path is not None else DEFAULT_ROBOT
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise DescriptionError(f"robot description {p} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise DescriptionError(f"robot description {p} is not valid TOML: {e}") from None
    return RobotFile(p.resolve(), data)


def load_toml(path: Path, what: str) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise DescriptionError(f"{what} {path} is not valid TOML: {e}") from None


class Table:
    """One TOML table with typed getters whose errors say where and what was expected."""

    def __init__(self, data: dict[str, Any], where: str, base_dir: Path):
        self.data = data
        self.where = where
        self.base_dir = base_dir

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def sub(self, key: str, optional: bool = False) -> "Table | None":
        v = self.data.get(key)
        if v is None:
            if optional:
                return None
            raise DescriptionError(f"{self.where}: missing table {key!r}")
        if not isinstance(v, dict):
            raise DescriptionError(f"{self.where}: {key!r} must be a table")
        return Table(v, f"{self.where}.{key}", self.base_dir)

    def subs(self, key: str) -> list["Table"]:
        v = self.data.get(key, [])
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            raise DescriptionError(f"{self.where}: {key!r} must be an array of tables ([[{key}]])")
        return [Table(t, f"{self.where}.{key}[{i}]", self.base_dir) for i, t in enumerate(v)]

    def number(self, key: str, default: float | None = None) -> float:
        v = self.data.get(key, default)
        if v is None:
            raise DescriptionError(f"{self.where}: missing number {key!r}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise DescriptionError(f"{self.where}: {key!r} must be a finite number, got {v!r}")
        return float(v)

    def numbers(self, key: str, n: int, default: list[float] | None = None) -> list[float]:
        v = self.data.get(key, default)
        if v is None:
            raise DescriptionError(f"{self.where}: missing {key!r} (a list of {n} numbers)")
        ok = isinstance(v, list) and len(v) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v
        )
        if not ok:
            raise DescriptionError(f"{self.where}: {key!r} must be a list of {n} finite numbers, got {v!r}")
        return [float(x) for x in v]

    def string(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        v = self.data.get(key, default)
        if not isinstance(v, str):
            raise DescriptionError(f"{self.where}: {key!r} must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise DescriptionError(f"{self.where}: {key!r} is {v!r}; allowed: {', '.join(choices)}")
        return v

    def raw(self, key: str) -> Any:
        if key not in self.data:
            raise DescriptionError(f"{self.where}: missing {key!r}")
        return self.data[key]

    def path(self, key: str) -> Path | None:
        v = self.data.get(key)
        if v is None:
            return None
        if not isinstance(v, str):
            raise DescriptionError(f"{self.where}: {key!r} must be a file path string")
        return (self.base_dir / v).resolve()
