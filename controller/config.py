"""Configuration: TOML files layered over the built-in defaults and checked against the typed settings.

Lookup order (the first that exists wins, the rest are not read): the `--config FILE` flag, `$WMRA_CONFIG`,
`/etc/wmra/wmra.toml`, then the defaults shipped in the package (`controller/defaults.toml`). A file found by
lookup is layered over the defaults, so it sets only what it changes. The schema is `controller.settings`: a key
it does not have, a value of another type or outside the field's allowed values is an error naming the key, the
value, what is allowed and the file (the defaults themselves are checked the same way). Command-line flags
override the file through `Config.override` and are checked alike. `Config.origins` says where each value came
from.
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
from controller.settings import SettingError, Settings, build_settings

SYSTEM_CONFIG = Path("/etc/wmra/wmra.toml")
ENV_VAR = "WMRA_CONFIG"
DEFAULTS_NAME = "defaults.toml"
DEFAULTS_SOURCE = "built-in defaults"


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: configuration file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.object[e.start]:#04x} at offset {e.start})") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None


def load_defaults() -> dict[str, Any]:
    text = resources.files("controller").joinpath(DEFAULTS_NAME).read_text()
    return tomllib.loads(text)


def _merge(base: dict[str, Any], overlay: dict[str, Any], source: str, origins: dict[str, str],
           prefix: str = "") -> None:
    """Layer `overlay` onto `base` in place, refusing keys the defaults do not have; `origins` records the source of
    each value set. Types and ranges are checked afterwards, on the whole (`_checked`)."""
    for key, value in overlay.items():
        dotted = f"{prefix}{key}"
        if key not in base:
            known = ", ".join(sorted(base)) or "none"
            raise ConfigError(f"{source}: unknown key '{dotted}' (known here: {known})")
        default = base[key]
        if isinstance(default, dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: key '{dotted}' must be a table, got {type(value).__name__}")
            _merge(default, value, source, origins, dotted + ".")
            continue
        base[key] = float(value) if type(default) is float and type(value) is int else value
        origins[dotted] = source


def _checked(data: dict[str, Any], origins: dict[str, str]) -> Settings:
    """The typed settings of merged tables, or ConfigError naming the source of the offending value."""
    try:
        return build_settings(data)
    except SettingError as e:
        raise ConfigError(f"{origins.get(e.key, DEFAULTS_SOURCE)}: {e}") from None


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
    """Checked configuration: nested tables, read as `config["safety"]["ee_speed_max_m_s"]`, and the same values
    typed in `settings`. `origins` maps a dotted key to where its value came from when it is not the default."""

    data: dict[str, Any]
    settings: Settings
    source: str = DEFAULTS_SOURCE
    overrides: dict[str, Any] = field(default_factory=dict)
    origins: dict[str, str] = field(default_factory=dict)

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
        data, origins = copy.deepcopy(self.data), dict(self.origins)
        _merge(data, nested, "command line", origins)
        self.settings = _checked(data, origins)  # nothing changes unless the whole stays valid
        self.data, self.origins = data, origins
        self.overrides[dotted] = value

    def origin(self, dotted: str) -> str:
        """Where a key's value came from: the built-in defaults, a file's path, or the command line."""
        return self.origins.get(dotted, DEFAULTS_SOURCE)


def _config(overlay: dict[str, Any] | None, source: str) -> Config:
    data, origins = load_defaults(), {}
    if overlay is not None:
        _merge(data, overlay, source, origins)
    return Config(data, _checked(data, origins), source=source if overlay is not None else DEFAULTS_SOURCE,
                  origins=origins)


def load_config(flag: str | os.PathLike | None = None) -> Config:
    path = find_config_file(flag)
    if path is None:
        return _config(None, DEFAULTS_SOURCE)
    return _config(_read_toml(path), str(path))


def parse_config_text(text: str, source: str = "<text>") -> Config:
    """Check configuration given as TOML text (used by tests and by the install script's check)."""
    try:
        overlay = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None
    return _config(copy.deepcopy(overlay), source)
