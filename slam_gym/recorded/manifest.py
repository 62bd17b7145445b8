"""Logs registered in the data directory, so that every process sees them: the manifest ``datasets.toml``.

:func:`register_log` saves a :class:`~slam_gym.recorded.RecordedLog` under ``<data dir>/logs/<name>.npz`` and adds
an entry to ``<data dir>/datasets.toml``; ``gym.make("SlamGym/RecordedLog-v0", log=name)``, ``slam-gym run``,
``slam-gym leaderboard`` and ``slam_gym.evaluate`` then find it by name in any process whose data directory
(``SLAM_GYM_DATA``, or ``data_dir``) holds the manifest. An entry (TOML, editable by hand)::

    [logs.carpark]
    file = "logs/carpark.npz"          # relative to the data directory
    sha256 = "..."                     # the file's digest, checked when the log is read
    motion = { model = "velocity" }    # or { model = "ackermann", wheelbase = 2.83, ... }
    sensor = { model = "range_bearing" }
    settings = { range_noise = 0.2, bearing_noise = 0.02, max_range = 30.0 }   # env keywords

The models are named, not pickled: ``velocity`` and ``ackermann`` (:mod:`slam_gym.models`' motion models) and
``range_bearing`` (its sensor), each with its dataclass fields. A model of your own is written as
``model = "module:Class"`` with its fields; reading such an entry imports that module and so runs its code, which
needs ``allow_import=True`` (``--env-kwarg allow_import=true``). Nothing else in the manifest or the log file runs
code (the file is read with ``allow_pickle=False``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .. import datasets, models
from ..env import check_false_return_rate, check_gospa_c
from .log import RecordedLog, load_log, log_scenario
from .source import episode_frames

__all__ = ["MANIFEST", "LOG_FOLDER", "MOTION_MODELS", "SENSOR_MODELS", "RegisteredLog", "register_log",
           "registered_logs", "load_registered", "model_spec", "model_from_spec"]

MANIFEST = "datasets.toml"  #: the manifest's file name in the data directory
LOG_FOLDER = "logs"  #: where :func:`register_log` saves the logs, in the data directory
#: the motion models a manifest names (those of :mod:`slam_gym.models` with a 2-D input, as the replay holds)
MOTION_MODELS = {"velocity": models.VelocityMotion, "ackermann": models.AckermannMotion}
#: the sensors a manifest names (range and bearing, as the replay's field of view and clutter are)
SENSOR_MODELS = {"range_bearing": models.RangeBearingSensor}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_ENTRY_KEYS = {"file", "sha256", "motion", "sensor", "settings"}


@dataclass(frozen=True)
class RegisteredLog:
    """A log of the manifest, read: the log, its models, and the env keywords it is played with."""

    name: str
    log: RecordedLog
    motion_model: object
    sensor_model: object
    settings: dict
    path: Path


def _builtins(kind: str) -> dict:
    return MOTION_MODELS if kind == "motion" else SENSOR_MODELS


def model_spec(model, kind: str) -> dict:
    """The manifest's description of a model object: ``{"model": name, **fields}``.

    Parameters
    ----------
    model : a model of :mod:`slam_gym.models` or a dataclass of your own (written as ``module:Class``)
    kind : ``"motion"`` or ``"sensor"``
    """
    table = _builtins(kind)
    name = next((n for n, cls in table.items() if type(model) is cls), None)
    if name is None:
        name = f"{type(model).__module__}:{type(model).__qualname__}"
    fields = {f.name: getattr(model, f.name) for f in dataclasses.fields(model)
              if f.init and getattr(model, f.name) != f.default} if dataclasses.is_dataclass(model) else {}
    fields = {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}  # TOML arrays
    return {"model": name, **fields}


def model_from_spec(spec, kind: str, allow_import: bool = False):
    """A model object from the manifest's description (see :func:`model_spec`).

    Raises
    ------
    ValueError
        for an unknown name, bad fields, or a ``module:Class`` without ``allow_import``
    """
    if not (isinstance(spec, dict) and isinstance(spec.get("model"), str)):
        raise ValueError(f"a {kind} model in the manifest must be a table with model = \"name\", got {spec!r}")
    name = spec["model"]
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in spec.items() if k != "model"}  # TOML arrays
    table = _builtins(kind)
    if name in table:
        cls = table[name]
    elif ":" in name:
        if not allow_import:
            raise ValueError(f"the manifest names the {kind} model {name!r}, which would import that module and run "
                             "its code: pass allow_import=True (--env-kwarg allow_import=true) to allow it")
        module, _, attr = name.partition(":")
        cls = getattr(importlib.import_module(module), attr)
    else:
        raise ValueError(f"unknown {kind} model {name!r}; known: {sorted(table)} (or module:Class with allow_import)")
    try:
        return cls(**fields)
    except TypeError as exc:
        raise ValueError(f"{kind} model {name!r}: {exc}") from None


def _manifest_path(data_dir=None) -> Path:
    return datasets.data_dir(data_dir) / MANIFEST


def registered_logs(data_dir=None) -> dict[str, dict]:
    """The manifest's entries, ``{name: entry}`` ({} without a manifest).

    Raises
    ------
    DataNotFoundError
        without a data directory; ValueError for a manifest that does not parse or is not a table of logs
    """
    path = _manifest_path(data_dir)
    if not path.is_file():
        return {}
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"cannot read the manifest {path}: {exc}") from None
    unknown = set(doc) - {"logs"}
    logs = doc.get("logs", {})
    if unknown or not isinstance(logs, dict) or not all(isinstance(v, dict) for v in logs.values()):
        raise ValueError(f"the manifest {path} must hold only [logs.<name>] tables, got keys {sorted(doc)}")
    return logs


def load_registered(name: str, data_dir=None, allow_import: bool = False) -> RegisteredLog:
    """Read a registered log: its file (checked against the manifest's digest), its models and its settings.

    Raises
    ------
    ValueError
        for a name that is not registered (the message lists those that are) or an entry that is not valid;
        :class:`~slam_gym.datasets.DataNotFoundError` for a missing file, :class:`~slam_gym.datasets.DataCorruptError`
        for a file whose digest is not the registered one
    """
    root = datasets.data_dir(data_dir)
    logs = registered_logs(root)
    if name not in logs:
        raise ValueError(f"no log {name!r} is registered in {root / MANIFEST}; registered: {sorted(logs)} "
                         "(slam_gym.recorded.register_log adds one)")
    entry = logs[name]
    unknown = set(entry) - _ENTRY_KEYS
    if unknown or not isinstance(entry.get("file"), str):
        raise ValueError(f"manifest entry {name!r}: needs file = \"...\" and only the keys {sorted(_ENTRY_KEYS)}, "
                         f"got {sorted(entry)}")
    rel = Path(entry["file"])
    if rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"manifest entry {name!r}: file must be a path inside the data directory, got {rel}")
    path = root / rel
    if not path.is_file():
        raise datasets.DataNotFoundError(f"registered log {name!r}: its file {path} is missing")
    with open(path, "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
    if entry.get("sha256") is not None and digest != entry["sha256"]:
        raise datasets.DataCorruptError(f"registered log {name!r}: {path} has SHA-256 {digest}, the manifest says "
                                        f"{entry['sha256']}; register it again if the change is yours")
    settings = entry.get("settings", {})
    if not isinstance(settings, dict):
        raise ValueError(f"manifest entry {name!r}: settings must be a table, got {settings!r}")
    return RegisteredLog(name, load_log(path), model_from_spec(entry.get("motion", {"model": "velocity"}), "motion",
                                                               allow_import),
                         model_from_spec(entry.get("sensor", {"model": "range_bearing"}), "sensor", allow_import),
                         dict(settings), path)


def register_log(name: str, log: RecordedLog, motion_model=None, sensor_model=None, *, data_dir=None,
                 overwrite: bool = False, **settings) -> Path:
    """Save ``log`` in the data directory and add it to the manifest, so that any process can play it by name.

    Parameters
    ----------
    name : letters, digits, ``_``, ``.``, ``-`` (the ``log`` keyword of ``SlamGym/RecordedLog-v0``)
    log : the log
    motion_model, sensor_model : the models (default :class:`~slam_gym.models.VelocityMotion`,
        :class:`~slam_gym.models.RangeBearingSensor`), written by name (:func:`model_spec`)
    data_dir : the data directory (default ``SLAM_GYM_DATA``)
    overwrite : replace a log of this name (refused otherwise)
    settings : env keywords stored with the entry: Scenario fields, ``gospa_c``, ``false_return_rate`` (plain
        values: numbers, strings, booleans, lists)

    Returns
    -------
    Path, the manifest

    Raises
    ------
    ValueError
        for a bad name, a name already registered (without ``overwrite``), or settings the env refuses (checked by
        building the env once, before anything is written)
    """
    import tomli_w

    if not (isinstance(name, str) and _NAME.match(name)):
        raise ValueError(f"a log name must be letters, digits, '_', '.' or '-' (not starting with one of the last "
                         f"three), got {name!r}")
    if not isinstance(log, RecordedLog):
        raise ValueError(f"log must be a RecordedLog, got {type(log).__name__}")
    root = datasets.data_dir(data_dir)
    logs = registered_logs(root)
    if name in logs and not overwrite:
        raise ValueError(f"a log {name!r} is registered already in {root / MANIFEST}; pass overwrite=True to "
                         "replace it")
    motion_model = models.VelocityMotion() if motion_model is None else motion_model
    sensor_model = models.RangeBearingSensor() if sensor_model is None else sensor_model
    _check_settings(log, motion_model, sensor_model, settings)
    entry = {"file": f"{LOG_FOLDER}/{name}.npz", "motion": model_spec(motion_model, "motion"),
             "sensor": model_spec(sensor_model, "sensor"), "settings": dict(settings)}
    try:
        tomli_w.dumps({"logs": {**logs, name: entry}})  # what cannot be written fails before anything is
    except TypeError as exc:
        raise ValueError(f"register_log: settings must be plain values (numbers, strings, booleans, lists): "
                         f"{exc}") from None
    path = log.save(root / entry["file"])
    with open(path, "rb") as f:
        entry["sha256"] = hashlib.file_digest(f, "sha256").hexdigest()
    manifest = root / MANIFEST
    tmp = manifest.with_suffix(".toml.tmp")
    tmp.write_text(tomli_w.dumps({"logs": {**logs, name: entry}}))
    os.replace(tmp, manifest)  # a reader sees the old manifest or the new one, never half of it
    return manifest


def _check_settings(log: RecordedLog, motion_model, sensor_model, settings: dict) -> None:
    """Refuse the settings the env would refuse (ValueError naming the field), before anything is written."""
    rest = dict(settings)
    check_gospa_c(rest.pop("gospa_c", None))
    check_false_return_rate(rest.pop("false_return_rate", None))
    if "p_detect_fn" in rest:
        raise ValueError("register_log: p_detect_fn is code, which a manifest does not hold; pass it to the env")
    max_frames = episode_frames(rest.pop("episode_steps", None))
    for key in ("render_mode", "expose_truth", "kernels", "data_dir", "allow_import"):
        if key in rest:
            raise ValueError(f"register_log: {key} is a setting of the session, not of the log; pass it to the env")
    scenario = log_scenario(log, motion_model).replace(**rest)  # unknown or bad Scenario fields raise here
    n = log.source(scenario, motion_model, sensor_model).n_frames
    if max_frames is not None and max_frames > n:
        raise ValueError(f"register_log: episode_steps={max_frames}, but the log has {n} frames in view")
