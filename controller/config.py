"""Configuration: TOML files validated against the built-in defaults.

Lookup order (the first that exists wins, the rest are not read): the `--config FILE` flag, `$WMRA_CONFIG`,
`/etc/wmra/wmra.toml`, then the defaults shipped in the package (`controller/defaults.toml`). A file found by
lookup is layered over the defaults, so it sets only what it changes. The defaults are also the schema: a key that
is not in them, or a value of another type, is an error naming the key and the file. Command-line flags override
the file through `Config.override`.
"""

from __future__ import annotations

import copy
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from controller.errors import ConfigError

SYSTEM_CONFIG = Path("/etc/wmra/wmra.toml")
ENV_VAR = "WMRA_CONFIG"
DEFAULTS_NAME = "defaults.toml"


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: configuration file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None


def load_defaults() -> dict[str, Any]:
    text = resources.files("controller").joinpath(DEFAULTS_NAME).read_text()
    return tomllib.loads(text)


def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "a table"}.get(type(value), type(value).__name__)


def _merge(base: dict[str, Any], overlay: dict[str, Any], source: str, prefix: str = "") -> None:
    """Layer `overlay` onto `base` in place, refusing keys and types the defaults do not have."""
    for key, value in overlay.items():
        dotted = f"{prefix}{key}"
        if key not in base:
            known = ", ".join(sorted(base)) or "none"
            raise ConfigError(f"{source}: unknown key '{dotted}' (known here: {known})")
        default = base[key]
        if isinstance(default, dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: key '{dotted}' must be a table, got {_type_name(value)}")
            _merge(default, value, source, dotted + ".")
            continue
        ok = type(value) is type(default) or (type(default) is float and type(value) is int)
        if not ok:
            raise ConfigError(f"{source}: key '{dotted}' must be {_type_name(default)}, got {_type_name(value)}")
        base[key] = float(value) if type(default) is float else value


def find_config_file(flag: str | os.PathLike | None) -> Path | None:
    """The file the lookup order selects, or None for the built-in defaults alone."""
    if flag:
        return Path(flag)
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    if SYSTEM_CONFIG.exists():
        return SYSTEM_CONFIG
    return None


@dataclass
class Config:
    """Validated configuration: nested tables, read as `config["safety"]["ee_speed_max_m_s"]`."""

    data: dict[str, Any]
    source: str = "built-in defaults"
    overrides: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, section: str) -> Any:
        return self.data[section]

    def get(self, dotted: str) -> Any:
        node: Any = self.data
        for part in dotted.split("."):
            node = node[part]
        return node

    def override(self, dotted: str, value: Any) -> None:
        """Apply a command-line flag; it is checked against the schema like a file's key."""
        parts = dotted.split(".")
        nested: dict[str, Any] = value
        for part in reversed(parts):
            nested = {part: nested}
        _merge(self.data, nested, "command line")
        self.overrides[dotted] = value


def load_config(flag: str | os.PathLike | None = None) -> Config:
    data = load_defaults()
    path = find_config_file(flag)
    if path is None:
        return Config(data)
    _merge(data, _read_toml(path), str(path))
    return Config(data, source=str(path))


def parse_config_text(text: str, source: str = "<text>") -> Config:
    """Validate configuration given as TOML text (used by tests and by the install script's check)."""
    data = load_defaults()
    try:
        overlay = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None
    _merge(data, copy.deepcopy(overlay), source)
    return Config(data, source=source)
