"""Plant parameters from TOML.

Layout (every key optional except ``model``; missing parameters take the defaults)::

    [plant]
    model = "hd_arm"        # "two_mass", "spong" or "hd_arm"
    substeps = 4            # RK4 sub-steps per control period

    [plant.params]
    J_l = 0.12              # kg*m^2, link side
    K1 = 4700.0             # N*m/rad, link side

An unknown key is an error naming the file, the table and the key, with the
closest valid name.
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from servo_rt.errors import InputError
from servo_rt.inputs import did_you_mean, read_text, unknown_key
from servo_rt.plant.model import PlantParams
from servo_rt.plant.params import PARAM_CLASSES

PLANT_KEYS = ("model", "substeps", "params")


def unknown_model(where: str, model: object, extra: tuple[str, ...] = (),
                  table: str = "plant") -> InputError:
    """``where: plant.model: unknown model 'two_mas'; did you mean 'two_mass'? (...)``."""
    known = (*extra, *PARAM_CLASSES)
    return InputError(f"{where}: {table}.model: unknown model {model!r}"
                      f"{did_you_mean(str(model), known)} (known: {', '.join(known)})")


def params_from_mapping(model: str, values: dict[str, Any], where: str,
                        table: str = "plant.params", scope: str = "") -> PlantParams:
    """The model's parameters; ``where`` (the file) and ``table`` name an unknown key,
    ``scope`` (e.g. ``"nodes[2]: "``) a bad value."""
    if model not in PARAM_CLASSES:
        raise unknown_model(where, model)
    cls = PARAM_CLASSES[model]
    names = cls.names()
    for key in values:
        if key not in names:
            raise unknown_key(where, f"{table}.{key}", names)
    try:
        return cls(**values)  # type: ignore[return-value]
    except InputError as exc:
        raise InputError(f"{where}: {scope}{exc}") from None


def plant_from_table(doc: dict[str, Any], where: str) -> tuple[PlantParams, int]:
    """(params, substeps) from the parsed TOML document's ``[plant]`` table."""
    if "plant" not in doc:
        raise InputError(f"{where}: missing table [plant]")
    table = doc["plant"]
    if not isinstance(table, dict):
        raise InputError(f"{where}: [plant] must be a table")
    for key in table:
        if key not in PLANT_KEYS:
            raise unknown_key(where, f"plant.{key}", PLANT_KEYS)
    if "model" not in table:
        raise InputError(f"{where} [plant]: missing key 'model' (one of "
                         f"{', '.join(PARAM_CLASSES)})")
    model = table["model"]
    if not isinstance(model, str):
        raise InputError(f"{where} [plant] model: must be a string, got {model!r}")
    substeps = table.get("substeps", 4)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise InputError(f"{where} [plant] substeps: must be an integer >= 1, got {substeps!r}")
    values = table.get("params", {})
    if not isinstance(values, dict):
        raise InputError(f"{where} [plant] params: must be a table")
    return params_from_mapping(model, values, where), substeps


def load_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as a dict; InputError for a missing, binary or malformed file."""
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None


def load_plant(path: str | Path) -> tuple[PlantParams, int]:
    return plant_from_table(load_toml(path), str(path))
