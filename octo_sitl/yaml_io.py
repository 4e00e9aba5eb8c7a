"""YAML documents read with libyaml's C parser where PyYAML has it (about ten times the pure-Python
loader's speed: every process reads the airframe and the scenario at start-up), with the same
safe semantics and the same yaml.YAMLError on bad input."""

from __future__ import annotations

from typing import Any

import yaml

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def safe_load(text: str) -> Any:
    """As yaml.safe_load(text)."""
    return yaml.load(text, Loader=_LOADER)  # noqa: S506 - a safe loader


def load_mapping(text: str, where: str) -> dict:
    """The YAML mapping in `text`; ConfigError naming `where` for invalid YAML or another
    top-level type (what the airframe and world files share)."""
    from octo_sitl.errors import ConfigError

    try:
        doc = safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: not valid YAML: {' '.join(str(e).split())}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected a mapping at the top level")
    return doc
