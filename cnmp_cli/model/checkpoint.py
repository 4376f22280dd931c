"""Checkpoints: weights in safetensors, everything else in JSON. Loading never unpickles.

``<stem>.safetensors`` holds tensors; ``<stem>.json`` holds the architecture, the channels, the
normalization statistics and, for the training state, the optimizer's non-tensor state.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from cnmp_cli.data.files import read_text
from cnmp_cli.errors import CnmpError
from cnmp_cli.model.cnmp import CNMP, parameter_shapes
from cnmp_cli.model.spec import ModelSpec

CHECKPOINT_FORMAT = "cnmp-checkpoint"
CHECKPOINT_VERSION = 2  # 2: the JSON holds the weights' SHA-256


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _split_tensors(obj, prefix: str, tensors: dict[str, torch.Tensor]):
    """A JSON skeleton of ``obj`` with each tensor moved into ``tensors`` under a dotted key."""
    if isinstance(obj, torch.Tensor):
        tensors[prefix] = obj.detach().cpu().contiguous()
        return {"__tensor__": prefix}
    if isinstance(obj, dict):
        return {"__dict__": [[k, _split_tensors(v, f"{prefix}.{k}", tensors)] for k, v in obj.items()]}
    if isinstance(obj, list | tuple):
        return [_split_tensors(v, f"{prefix}.{i}", tensors) for i, v in enumerate(obj)]
    return obj


def _join_tensors(skeleton, tensors: dict[str, torch.Tensor]):
    if isinstance(skeleton, dict) and "__tensor__" in skeleton:
        return tensors[skeleton["__tensor__"]]
    if isinstance(skeleton, dict) and "__dict__" in skeleton:
        return {k: _join_tensors(v, tensors) for k, v in skeleton["__dict__"]}
    if isinstance(skeleton, list):
        return [_join_tensors(v, tensors) for v in skeleton]
    return skeleton


def save_checkpoint(stem: Path, model: CNMP, spec: ModelSpec, info: dict, state: dict | None = None) -> None:
    """Write ``stem.safetensors`` and ``stem.json`` atomically; the JSON holds the weights file's SHA-256,
    which every load checks.

    ``state`` (optional) is extra nested state with tensors, e.g. the optimizer's and the RNG's.
    """
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    skeleton = _split_tensors(state, "state", tensors) if state is not None else None
    weights = stem.with_suffix(".safetensors")
    tmp = weights.with_name(weights.name + ".tmp")
    save_file(tensors, str(tmp))
    meta = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        **spec.to_json(),
        "info": info,
        "state": skeleton,
        "weights_sha256": file_sha256(tmp),
    }
    os.replace(tmp, weights)
    _atomic_write(stem.with_suffix(".json"), lambda p: p.write_text(json.dumps(meta, indent=1)))


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes, as hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_meta(meta_path: Path) -> dict:
    """A checkpoint's JSON, or one error line: never unpickled, never taken as text it is not."""
    try:
        meta = json.loads(read_text(meta_path, "a model description in JSON"))
    except json.JSONDecodeError as exc:
        raise CnmpError(f"{meta_path}: not valid JSON ({exc.msg})") from exc
    except RecursionError:
        raise CnmpError(f"{meta_path}: nested too deeply, expected a model description") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise CnmpError(f"{meta_path}: format {found!r}, expected {CHECKPOINT_FORMAT!r}")
    version = meta.get("version", 1)
    if type(version) is not int or version < 1:
        raise CnmpError(f"{meta_path}: version {version!r}, expected a whole number >= 1")
    if version > CHECKPOINT_VERSION:
        raise CnmpError(
            f"{meta_path}: written by a newer cnmp (version {version}); this cnmp reads checkpoints up to "
            f"version {CHECKPOINT_VERSION}: upgrade cnmp to load it"
        )
    return meta


def check_weights(weights: Path, meta: dict, meta_path: Path, spec: ModelSpec) -> None:
    """The weights file's content against the hash in ``meta`` (written since version 2), and its
    tensors' shapes, read from its header, against those ``spec`` declares: before anything is
    allocated, so that a corrupt or hostile run folder is one error line."""
    hashed = meta.get("version", 1) >= 2 or "weights_sha256" in meta  # version 1 files have no hash
    if hashed and file_sha256(weights) != meta.get("weights_sha256"):
        raise CnmpError(
            f"{weights}: its content does not match the SHA-256 in {meta_path.name}: the checkpoint "
            "is corrupt or was changed; retrain, or restore the run folder"
        )
    try:
        with safe_open(str(weights), framework="pt") as header:
            names = [k for k in header.keys() if k.startswith("model.")]  # noqa: SIM118 (no __iter__)
            found = {k[len("model.") :]: tuple(header.get_slice(k).get_shape()) for k in names}
    except (SafetensorError, OSError) as exc:
        raise CnmpError(f"{weights}: not a readable safetensors file ({exc})") from exc
    expected = parameter_shapes(spec.config)
    for key in sorted(set(expected) | set(found)):
        if expected.get(key) != found.get(key):
            raise CnmpError(
                f"{weights}: weights do not match {meta_path.name} ({key}: {found.get(key)} in the weights, "
                f"{expected.get(key)} from the model description)"
            )


def load_checkpoint(stem: Path, device: str = "cpu") -> tuple[CNMP, ModelSpec, dict, dict | None]:
    """Read a checkpoint written by ``save_checkpoint``: (model in eval mode, spec, info, state)."""
    weights, meta_path = stem.with_suffix(".safetensors"), stem.with_suffix(".json")
    for p in (weights, meta_path):
        if not p.is_file():
            raise CnmpError(f"{p}: missing, expected a checkpoint written by cnmp train")
    meta = read_meta(meta_path)
    spec = ModelSpec.from_json(meta, str(meta_path))
    check_weights(weights, meta, meta_path, spec)
    try:
        tensors = load_file(str(weights), device=device)
    except (SafetensorError, OSError) as exc:
        raise CnmpError(f"{weights}: not a readable safetensors file ({exc})") from exc
    model = CNMP(spec.config).to(device)
    own = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
    try:
        model.load_state_dict(own)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise CnmpError(f"{weights}: weights do not match {meta_path} ({first})") from exc
    model.eval()
    try:
        state = _join_tensors(meta["state"], tensors) if meta.get("state") is not None else None
    except (KeyError, TypeError, ValueError) as exc:
        raise CnmpError(f"{meta_path}: its training state does not match the weights file ({exc})") from exc
    info = meta.get("info", {})
    if not isinstance(info, dict):
        raise CnmpError(f"{meta_path}: info is {info!r}, expected a JSON object")
    return model, spec, info, state
