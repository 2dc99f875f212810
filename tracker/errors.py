"""Errors the product raises on bad input: each names the file and the field at fault."""
import numbers

import numpy as np


class InputError(ValueError):
    """Bad user input (a file, a config field, a frame): the message says which and why."""


def is_length(x) -> bool:
    """A finite real number >= 0 (numpy scalars too), not a bool: what a length or depth setting
    in metres must be (the configs' checks name the field when it is not)."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and bool(np.isfinite(x)) and x >= 0


def is_count(x) -> bool:
    """An integer (numpy integers too), not a bool: what a count setting must be (the range is the
    caller's to check and name)."""
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


class FrameError(InputError):
    """A depth/colour frame that cannot be used (wrong dtype, shape, all invalid)."""


def load_yaml_mapping(path, what: str, known: set | None = None) -> dict:
    """A YAML file holding a mapping, with clear errors: missing file, bad YAML, not a mapping,
    unknown keys (when ``known`` is given). ``what`` names the file's role in messages."""
    from pathlib import Path

    import yaml

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise InputError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a mapping" + (f" with keys {sorted(known)}" if known else ""))
    if known is not None:
        unknown = sorted(set(doc) - set(known))
        if unknown:
            raise InputError(f"{path}: unknown key(s) {unknown} (known: {sorted(known)})")
    return doc
