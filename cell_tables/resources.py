"""Where the package's shipped files are: next to the sources in a checkout, or in the
installed ``share/cell_mapping_control/`` of a colcon or pip install."""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "cell_mapping_control"
_CHECKOUT_CONFIG = Path(__file__).resolve().parent.parent / "config"


def user_cache_dir(kind: str) -> Path:
    """``$XDG_CACHE_HOME/cell_mapping_control/<kind>`` (``~/.cache`` without it): where the
    package keeps what it builds for this machine (the C runtime's libraries, numba kernels);
    not created here."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / PACKAGE / kind


def config_dir() -> Path:
    """The ``config/`` folder: the checkout's, else the install space's share folder."""
    if (_CHECKOUT_CONFIG / "nodes.yaml").is_file():
        return _CHECKOUT_CONFIG
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    for prefix in prefixes:
        candidate = Path(prefix) / "share" / PACKAGE / "config"
        if (candidate / "nodes.yaml").is_file():
            return candidate
    from .errors import ConfigError
    raise ConfigError(f"no config folder of {PACKAGE}: looked in {_CHECKOUT_CONFIG} and in "
                      f"share/{PACKAGE}/config under {prefixes}")


def config_path(path) -> Path:
    """``path`` as given if absolute, else relative to :func:`config_dir` (a shipped file's
    name, e.g. ``robots/puma560.urdf``, that must resolve on any install)."""
    path = Path(path)
    return path if path.is_absolute() else config_dir() / path


#: The files a robot's name finds in ``config/`` (no list of robots: a robot is its files).
#: ``<robot>_nodes.yaml``, ``<robot>_tasks.yaml``: its node parameters and default tasks (a
#: robot without them gets the generic ``nodes.yaml`` and ``tasks.yaml``, the pendulum's);
#: ``robots/<robot>_mismatch.yaml``: its benchmarks' and soak's mismatched plant.
GENERIC_FILES = ("nodes.yaml", "tasks.yaml")


#: A mismatch file's optional key: the words the benchmarks label its plant with.
MISMATCH_DESCRIPTION_KEY = "description"


def mismatch_file(robot: str, config_folder=None) -> Path | None:
    """``robots/<robot>_mismatch.yaml``: in ``config_folder`` (a user's compile config's
    folder, where their robot's other files are) if it is there, else in the package's
    ``config/``; None where neither has one."""
    folders = ([Path(config_folder)] if config_folder is not None else []) + [config_dir()]
    for folder in folders:
        path = folder / "robots" / f"{robot}_mismatch.yaml"
        if path.is_file():
            return path
    return None


def benchmark_mismatch(robot: str, config_folder=None, *, with_description: bool = False):
    """The model overrides (:meth:`Model.with_params`) of ``robot``'s mismatched plant, or {}
    for a robot without one (:func:`mismatch_file`): model parameters unmodelled by every
    controller, where ``friction_file`` names a file of friction parameters beside it (the
    PUMA: a 2 kg payload and the published friction). ``with_description``: (overrides,
    the file's ``description``, else "<file name>, unmodelled"; "" without a file)."""
    path = mismatch_file(robot, config_folder)
    if path is None:
        return ({}, "") if with_description else {}
    overrides = dict(read_yaml_mapping(path, "a mismatched plant's model parameters"))
    description = str(overrides.pop(MISMATCH_DESCRIPTION_KEY, f"{path.name}, unmodelled"))
    friction_file = overrides.pop("friction_file", None)
    if friction_file is not None:
        overrides = {**read_yaml_mapping(path.parent / friction_file, "model parameters"),
                     **overrides}
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return (overrides, description) if with_description else overrides


def read_yaml_mapping(path, what: str):
    """The mapping a YAML file holds; an unreadable file or anything but a mapping at the top
    level raises :class:`ConfigError` naming the file and ``what`` it should hold."""
    import yaml

    from .errors import ConfigError
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read {what}: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping of {what} instead of {doc!r}")
    return doc


def check_keys(mapping, required, where: str, optional=(), section: str | None = None) -> None:
    """Refuse a mapping with a key outside ``required`` and ``optional`` or without one of
    ``required``: :class:`ConfigError` naming ``where`` (the file), the ``section`` if given,
    and the keys. Every configuration reader checks its sections with this."""
    from .errors import ConfigError
    in_section = "" if section is None else f" in section {section!r}"
    unknown = sorted(set(mapping) - set(required) - set(optional))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}{in_section}; expected "
                          f"{sorted(required)}"
                          + (f" and optionally {sorted(optional)}" if optional else ""))
    missing = sorted(set(required) - set(mapping))
    if missing:
        raise ConfigError(f"{where}: missing key(s) {missing}{in_section}")


def robot_name(model_kind: str, model_params: dict | None = None) -> str:
    """The robot a model is: its URDF file's stem for a ``serial_arm`` (``puma560``), else
    its kind (``pendulum``). ``model_params``: the model's :meth:`params` (a table file's)."""
    if model_kind == "serial_arm" and model_params:
        return Path(model_params["urdf_file"]).stem
    return model_kind


def nodes_params_file(robot: str = "pendulum") -> Path:
    """The shipped node parameters file for ``robot`` (:func:`robot_name`):
    ``config/<robot>_nodes.yaml``, else the generic ``nodes.yaml`` (the pendulum's; e.g. for
    the double integrator of the tests)."""
    return _robot_file(robot, "nodes", GENERIC_FILES[0])


def tasks_file(robot: str = "pendulum") -> Path:
    """The shipped default tasks file for ``robot``: ``config/<robot>_tasks.yaml``, else the
    generic ``tasks.yaml`` (as :func:`nodes_params_file`)."""
    return _robot_file(robot, "tasks", GENERIC_FILES[1])


def _robot_file(robot: str, what: str, generic: str) -> Path:
    own = config_dir() / f"{robot}_{what}.yaml"
    return own if own.is_file() else config_dir() / generic
