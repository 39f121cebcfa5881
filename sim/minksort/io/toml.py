"""Reading TOML files (scene presets, sweep files): errors name the file."""

from __future__ import annotations

import os
from typing import Union

try:
    import tomllib  # Python >= 3.11
except ModuleNotFoundError:  # pragma: no cover - Python 3.9/3.10: the tomli backport
    import tomli as tomllib  # type: ignore

__all__ = ["load_toml"]


def load_toml(path: Union[str, "os.PathLike[str]"], what: str = "file") -> dict:
    """The table of a TOML file; ``OSError`` if it is missing, ``ValueError`` if malformed."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise OSError(f"{path}: {what} missing") from None
    # TOMLDecodeError, bad UTF-8 (a ValueError too) or nesting deeper than the parser's stack
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: invalid TOML ({str(exc)[:200]})") from None
