"""Checkpoints: a directory of ``params.safetensors`` + ``config.json``; no pickle, no code runs on load.

Parameters are a pytree flattened to names like ``['encoder'][0]['w']``; loading rebuilds the pytree from a
template (the model's ``init`` under the stored config) and checks every name and shape against it, and every
tensor against the SHA-256 digest of its bytes stored in ``config.json`` (a flipped bit is a corrupt file, not a
model). Non-finite parameters are refused on save (a diverged training) and on load.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import jax
import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save

from armfleet.errors import ConfigError, FileFormatError
from armfleet.io import atomic_directory, read_json

FORMAT = "armfleet-checkpoint"
FORMAT_VERSION = 2


def _flatten(params) -> dict[str, np.ndarray]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(params)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def output_kind(kind: str) -> str:
    """The kind recorded in the output marker of a checkpoint directory of ``kind`` (see :mod:`armfleet.io`)."""
    return f"checkpoint-{kind}"


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def save_checkpoint(directory: str | Path, params, *, kind: str, config: dict, files: dict | None = None,
                    overwrite: bool = False, copies: dict | None = None) -> Path:
    """Write ``params``, ``config``, extra text ``files`` (name -> text) and copies of other directories
    (``copies``: subdirectory name -> source directory, e.g. the VAE a model needs) atomically (a temporary
    directory renamed into place; see :func:`armfleet.io.atomic_directory` for what may be replaced)."""
    tensors = _flatten(params)
    for name, value in tensors.items():
        if np.issubdtype(value.dtype, np.floating) and not np.all(np.isfinite(value)):
            raise ConfigError(f"parameter {name} holds NaN or inf: the training diverged, nothing was saved; "
                              "retrain with a lower --learning-rate")
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind, "config": config,
            "shapes": {k: list(v.shape) for k, v in tensors.items()},
            "sha256": {k: _digest(v) for k, v in tensors.items()}}
    with atomic_directory(directory, kind=output_kind(kind), overwrite=overwrite) as tmp:
        (tmp / "params.safetensors").write_bytes(st_save(tensors))
        (tmp / "config.json").write_text(json.dumps(meta, indent=1) + "\n")
        for name, text in (files or {}).items():
            (tmp / name).write_text(text)
        for name, source in (copies or {}).items():
            shutil.copytree(source, tmp / name, ignore=shutil.ignore_patterns(".*"))
    return Path(directory)


def read_config(directory: str | Path, *, kind: str) -> dict:
    """The stored config of a checkpoint of ``kind``; a clear error for another format, version or kind."""
    return _read_meta(Path(directory), kind)["config"]


#: what a checkpoint of each user-facing kind is and which command writes it: the error for a directory without one
KIND_SOURCES = {
    "vae": ("reference VAE", "the --out directory of `armfleet train-vae`"),
    "policy": ("sub-policy", "the --out directory of `armfleet train-policy`"),
    "meta": ("meta-model", "the --out directory of `armfleet meta-train`, or a shipped model (`armfleet models`)"),
    "adapted": ("adapted policy", "the --out directory of `armfleet adapt`"),
}


def _read_meta(directory: Path, kind: str) -> dict:
    if directory.is_dir() and not (directory / "config.json").exists() and kind in KIND_SOURCES:
        what, fix = KIND_SOURCES[kind]
        raise FileFormatError(f"{str(directory)!r} holds no armfleet {what} (no config.json in it): pass {fix}")
    meta = read_json(directory / "config.json", what="checkpoint config")
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise FileFormatError(
            f"{str(directory)!r} is {meta.get('format')!r} version {meta.get('format_version')!r}, expected "
            f"{FORMAT!r} version {FORMAT_VERSION}: retrain it with this armfleet"
        )
    if meta.get("kind") != kind:
        fix = f": pass {KIND_SOURCES[kind][1]}" if kind in KIND_SOURCES else ""
        raise FileFormatError(f"{str(directory)!r} holds a {meta.get('kind')!r} checkpoint, expected {kind!r}{fix}")
    if not isinstance(meta.get("config"), dict):
        raise FileFormatError(f"checkpoint {str(directory)!r} has no config object in config.json: retrain it")
    return meta


def load_checkpoint(directory: str | Path, template, *, kind: str):
    """Parameters shaped like ``template``, read from ``directory`` (checked name by name and shape by shape)."""
    directory = Path(directory)
    digests = _read_meta(directory, kind).get("sha256")
    if not isinstance(digests, dict):
        raise FileFormatError(f"checkpoint {str(directory)!r} records no tensor digests: retrain it")
    try:
        tensors = st_load((directory / "params.safetensors").read_bytes())
    except FileNotFoundError as exc:
        raise FileFormatError(f"checkpoint {str(directory)!r} lacks params.safetensors: retrain it") from exc
    except (OSError, SafetensorError, ValueError) as exc:
        raise FileFormatError(f"checkpoint {str(directory)!r} is corrupt ({exc}): retrain it") from exc
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for path, leaf in leaves:
        name = jax.tree_util.keystr(path)
        if name not in tensors:
            raise FileFormatError(f"checkpoint {str(directory)!r} lacks tensor {name}: it is another model")
        if tensors[name].shape != np.shape(leaf):
            raise FileFormatError(
                f"checkpoint {str(directory)!r}: {name} has shape {tensors[name].shape}, expected "
                f"{np.shape(leaf)}: it was trained with another architecture"
            )
        if digests.get(name) != _digest(tensors[name]):
            raise FileFormatError(f"checkpoint {str(directory)!r}: tensor {name} does not match its stored digest "
                                  "(the file is corrupt): copy it again or retrain")
        if np.issubdtype(tensors[name].dtype, np.floating) and not np.all(np.isfinite(tensors[name])):
            raise FileFormatError(f"checkpoint {str(directory)!r}: tensor {name} holds NaN or inf: retrain it")
        out.append(tensors[name])  # NumPy, bit-exact; callers move it to the device
    extra = set(tensors) - {jax.tree_util.keystr(p) for p, _ in leaves}
    if extra:
        raise FileFormatError(f"checkpoint {str(directory)!r} has unexpected tensors {sorted(extra)[:3]}")
    return jax.tree_util.tree_unflatten(treedef, out)
