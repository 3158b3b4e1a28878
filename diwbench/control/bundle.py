"""A trained PPO policy as one file, for deployment and for moving it between machines.

    diwbench export --checkpoint runs/outline            # -> runs/outline/policy.tar.gz
    diwbench evaluate --policy runs/outline/policy.tar.gz --task Outline-Noisy-v0

A run directory holds an Orbax checkpoint per epoch, each with the value network and nested
four folders deep; a printer's controller, a leaderboard entry or a copy to another machine
needs only the last policy. A bundle is a gzip-compressed tar archive of:

    diwbench_policy.json                          format name and version, task, step, source
    config.json                                   the run's config.json (env overrides, action
                                                  centre and scale, observation size)
    checkpoints/leg_<first step>/<steps into leg>/  a Brax PPO checkpoint of the last step with the
                                                  normaliser and policy parameters only, and its
                                                  ppo_network_config.json

so that, unpacked, it is a run directory that `diwbench.control.checkpoint.load_policy` reads as
any other (`checkpoint.export` writes one). The
value network is left out: inference does not use it (Brax's inference function reads params
0 and 1), and it halves the file (the default network: 6.1 MB against a 12.3 MB checkpoint).
A bundle cannot resume training; the run directory can.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tarfile
import tempfile
import zlib
from typing import Any, Iterator

FORMAT = "diwbench-policy"
VERSION = 1
MANIFEST = "diwbench_policy.json"
DEFAULT_NAME = "policy.tar.gz"


def is_bundle(path: str) -> bool:
    """True if `path` is a file that is a tar archive (a bundle, or a broken one: `read_manifest`
    says which)."""
    return os.path.isfile(path) and tarfile.is_tarfile(path)


_DAMAGED = (tarfile.TarError, OSError, EOFError, zlib.error)  # what a cut or corrupt archive raises


def _open(path: str) -> tarfile.TarFile:
    try:
        return tarfile.open(path, "r:*")
    except _DAMAGED as err:
        raise ValueError(f"policy bundle {path}: not a readable tar archive ({err})") from None


def _read_jsons(path: str, names: tuple[str, ...]) -> dict[str, Any]:
    """{name: parsed JSON} of the archive members `names`, read in one pass that stops once all
    are found (export writes them first, so the parameters are not decompressed); ValueError
    naming the file and member if one is missing, damaged or not JSON."""
    found: dict[str, Any] = {}
    with _open(path) as tar:
        try:
            for member in tar:  # tar.getmember() would read the whole archive first
                if member.name in names and member.isfile():
                    try:
                        found[member.name] = json.load(tar.extractfile(member))
                    except (json.JSONDecodeError, UnicodeDecodeError) as err:
                        raise ValueError(f"policy bundle {path}: {member.name} is not valid JSON ({err})") from None
                    if len(found) == len(names):
                        break
        except _DAMAGED as err:
            raise ValueError(f"policy bundle {path}: damaged archive ({err})") from None
    for name in names:
        if name not in found:
            raise ValueError(f"policy bundle {path}: no {name} in the archive (export it with "
                             f"`diwbench export`)")
    return found


def _checked_manifest(manifest: dict[str, Any], path: str) -> dict[str, Any]:
    if manifest.get("format") != FORMAT:
        raise ValueError(f"policy bundle {path}: {MANIFEST} has format {manifest.get('format')!r}, "
                         f"expected {FORMAT!r}")
    if manifest.get("version") != VERSION:
        raise ValueError(f"policy bundle {path}: format version {manifest.get('version')!r}, this diwbench "
                         f"reads version {VERSION}")
    return manifest


def read_manifest(path: str) -> dict[str, Any]:
    """The bundle's diwbench_policy.json; ValueError naming the file if it is not a bundle of a
    format this version reads."""
    return _checked_manifest(_read_jsons(path, (MANIFEST,))[MANIFEST], path)


def read_run_config(path: str) -> dict[str, Any] | None:
    """The run config.json stored in the bundle at `path` (without unpacking the parameters)."""
    found = _read_jsons(path, (MANIFEST, "config.json"))
    _checked_manifest(found[MANIFEST], path)
    return found["config.json"]


@contextlib.contextmanager
def unpacked(path: str) -> Iterator[str]:
    """The bundle unpacked into a temporary run directory (removed on exit); ValueError naming
    the file if it is not a bundle or is damaged."""
    read_manifest(path)
    with tempfile.TemporaryDirectory(prefix="diwbench_policy_") as tmp:
        with _open(path) as tar:
            try:
                # the "data" filter refuses absolute paths, links out of the folder and devices
                tar.extractall(tmp, filter="data")
            except _DAMAGED as err:
                raise ValueError(f"policy bundle {path}: damaged archive ({err})") from None
        yield tmp


def write(out: str, manifest: dict[str, Any], run: dict[str, Any], folder: str, top: str) -> None:
    """Write a bundle at `out`: `manifest` (completed with the format name and version) and the
    run record `run` first, then the folder `folder`/`top` as `top`/ (the checkpoint). The archive
    is written next to `out` under a temporary name and renamed into place, so an interrupted
    write never leaves a partial bundle under the final name."""
    manifest = {"format": FORMAT, "version": VERSION, **manifest}
    partial = out + ".partial"
    try:
        with tarfile.open(partial, "w:gz") as tar:
            for name, obj in ((MANIFEST, manifest), ("config.json", run)):
                data = json.dumps(obj, indent=2).encode()
                info = tarfile.TarInfo(name)
                info.size, info.mode = len(data), 0o644
                tar.addfile(info, io.BytesIO(data))
            tar.add(os.path.join(folder, top), arcname=top)
        os.replace(partial, out)
    finally:
        if os.path.exists(partial):
            os.remove(partial)


def sha256(path: str) -> str:
    """The hex sha256 of the file at `path` (a bundle's digest, for records)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
