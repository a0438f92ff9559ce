"""Typed config dataclasses: presets, ``key=value`` overrides and JSON round trips.

Every policy has one config dataclass whose defaults are the paper's sizes; a preset is a
named dict of overrides (``"tiny"`` for tests and CPU runs). Unknown keys and values of the
wrong type are :class:`~isp.errors.ConfigError`, never silently ignored.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, ClassVar, TypeVar

from isp.errors import ConfigError

C = TypeVar("C")


@dataclasses.dataclass
class PolicyConfig:
    """Fields every policy shares; subclasses add their own (and their ``presets``).

    Attributes:
        n_obs_steps: observation history T the network sees.
        horizon: length of the predicted action chunk.
        n_action_steps: how many of the predicted actions are executed (predict_action returns these).
        image_shape: (C, H, W) of the image as the network takes it (after cropping).
        workspace_center: world point (metres) that positions are taken relative to; a world
            rotation acts about this point.
    """

    presets: ClassVar[dict[str, dict[str, Any]]] = {}

    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    image_shape: tuple[int, int, int] = (3, 76, 76)
    workspace_center: tuple[float, float, float] = (0.0, 0.0, 0.8)

    def __post_init__(self) -> None:
        if self.n_action_steps > self.horizon:
            raise ConfigError(f"n_action_steps ({self.n_action_steps}) must be <= horizon ({self.horizon})")
        if self.n_obs_steps < 1:
            raise ConfigError(f"n_obs_steps must be >= 1, got {self.n_obs_steps}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Convert a JSON or command-line value to the annotated field type, or raise ConfigError."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"config key {key!r}: cannot read {value!r} as {annotation}")
    if origin is tuple:
        if isinstance(value, str):
            value = [v for v in value.strip("()[] ").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {key!r}: expected a tuple, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key) for v in value)
        if args and len(args) != len(value):
            raise ConfigError(f"config key {key!r}: expected {len(args)} values, got {len(value)} ({value!r})")
        return tuple(_coerce(v, a, key) for v, a in zip(value, args or [Any] * len(value)))
    if origin is dict and isinstance(value, str):
        return _parse_mapping(value, key)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
            return value.lower() in ("true", "1", "yes", "on")
        raise ConfigError(f"config key {key!r}: expected true/false, got {value!r}")
    if annotation is int:
        if isinstance(value, bool):
            raise ConfigError(f"config key {key!r}: expected an integer, got {value!r}")
        try:
            as_float = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"config key {key!r}: expected an integer, got {value!r}") from None
        if not as_float.is_integer():
            raise ConfigError(f"config key {key!r}: expected an integer, got {value!r}")
        return int(as_float)
    if annotation is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"config key {key!r}: expected a number, got {value!r}") from None
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r}: expected a string, got {value!r}")
        return value
    return value


def _parse_mapping(value: str, key: str) -> dict[str, str]:
    """A JSON object, or ``a=x,b=y`` pairs (a command-line value for a dict field)."""
    text = value.strip()
    if text.startswith("{"):
        try:
            parsed = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"config key {key!r}: not a JSON object ({exc})") from None
        if not isinstance(parsed, dict):
            raise ConfigError(f"config key {key!r}: expected a JSON object, got {value!r}")
        return parsed
    out = {}
    for pair in filter(None, (p.strip() for p in text.split(","))):
        name, sep, item = pair.partition("=")
        if not sep or not name.strip():
            raise ConfigError(f"config key {key!r}: expected NAME=VALUE pairs separated by commas, got {pair!r}")
        out[name.strip()] = item.strip()
    return out


def field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def build_config(cls: type[C], preset: str | None = None, **overrides: Any) -> C:
    """``cls`` with the preset's overrides, then the given overrides, applied and type-checked."""
    values: dict[str, Any] = {}
    if preset is not None:
        presets = getattr(cls, "presets", {})
        if preset not in presets:
            known = ", ".join(sorted(presets)) or "none"
            raise ConfigError(f"unknown preset {preset!r} for {cls.__name__} (known: {known})")
        values.update(presets[preset])
    values.update(overrides)
    return config_from_dict(cls, values)


def config_from_dict(cls: type[C], data: dict[str, Any]) -> C:
    """Build ``cls`` from a dict (JSON or parsed ``key=value`` strings); unknown keys raise."""
    types = field_types(cls)
    unknown = sorted(set(data) - set(types))
    if unknown:
        raise ConfigError(
            f"unknown config key(s) {', '.join(map(repr, unknown))} for {cls.__name__}; "
            f"known keys: {', '.join(sorted(types))}"
        )
    kwargs = {key: _coerce(value, types[key], key) for key, value in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from None


def replace_config(config: C, **overrides: Any) -> C:
    """A copy of ``config`` with type-checked overrides."""
    data = dataclasses.asdict(config)
    data.update(overrides)
    return config_from_dict(type(config), data)


def parse_overrides(items: list[str]) -> dict[str, str]:
    """``["lr=1e-4", "horizon=16"]`` -> ``{"lr": "1e-4", "horizon": "16"}`` (values typed later)."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        out[key.strip()] = value.strip()
    return out


def config_to_json(config: Any) -> str:
    return json.dumps(dataclasses.asdict(config), indent=2, sort_keys=True)
