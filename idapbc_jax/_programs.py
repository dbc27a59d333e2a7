"""Traced programs kept between processes: a second identical call skips tracing and lowering.

JAX's persistent compilation cache keeps XLA's compiled code, but every process still traces and
lowers each jitted function again, which is most of a warm command's start (seconds for a
gradient through a rollout). :func:`cached_jit` keeps the lowered program itself, serialised
with :mod:`jax.export`, in a folder set by :func:`use_program_cache` (the command line sets it
beside its compilation cache); without that folder it is plain :func:`jax.jit`.

A kept program is found again only for the same name, the same ``key`` (every value the function
closes over, or what they are computed from), the same argument shapes and dtypes, the same source
code of the package's modules, JAX version, float precision and devices. Anything that cannot be
read back is traced again.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

__all__ = ["use_program_cache", "program_cache_dir", "cached_jit"]

_DIR: Path | None = None
_CODE: str | None = None
_PACKAGES = ("idapbc_jax", "tuning", "identification")


def use_program_cache(path: str | os.PathLike | None) -> None:
    """Keep traced programs in ``path`` (created on first use); ``None`` turns it off."""
    global _DIR
    _DIR = None if path is None else Path(path)


def program_cache_dir() -> Path | None:
    """The folder of :func:`use_program_cache`, or ``None``."""
    return _DIR


def _code_fingerprint() -> str:
    """SHA-256 over the source of every module of the package and its applications."""
    global _CODE
    if _CODE is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parents[1]
        for pkg in _PACKAGES:
            for p in sorted((root / pkg).rglob("*.py")):
                h.update(str(p.relative_to(root)).encode())
                h.update(p.read_bytes())
        _CODE = h.hexdigest()
    return _CODE


def _digest(h, tree: Any) -> None:
    leaves, treedef = jax.tree.flatten(tree)
    h.update(str(treedef).encode())
    for x in leaves:
        if isinstance(x, (np.ndarray, jax.Array, np.generic)):
            a = np.asarray(x)
            h.update(f"{a.dtype}{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())
        else:
            h.update(repr(x).encode())


def _signature(args: tuple) -> str:
    """Shapes, dtypes (weak or not) and structure of arguments already put on a device."""
    leaves, treedef = jax.tree.flatten(args)
    return str([x.aval for x in leaves]) + str(treedef)


def _program_path(name: str, key: Any, signature: str) -> Path:
    assert _DIR is not None
    h = hashlib.sha256()
    for part in (
        _code_fingerprint(),
        jax.__version__,
        str(jax.config.read("jax_enable_x64")),
        jax.default_backend(),
        str(jax.device_count()),
        name,
        signature,
    ):
        h.update(part.encode())
        h.update(b"\0")
    _digest(h, key)
    return _DIR / f"{name}-{h.hexdigest()[:32]}.jaxexport"


def _read(path: Path) -> tuple[Any, Any] | None:
    """(the exported program, the structure of its outputs) kept at ``path``, or None."""
    if not path.is_file():
        return None
    try:
        blob, out_tree = pickle.loads(path.read_bytes())
        return jax.export.deserialize(bytearray(blob)), out_tree
    except Exception:  # noqa: BLE001 - a file that cannot be read back is traced again
        return None


def _load_or_export(name: str, fn: Callable, key: Any, args: tuple, signature: str) -> Callable:
    """The program of ``fn`` for ``args`` (of :func:`_signature` ``signature``): read back, or traced and kept.

    The program is exported as a function of the arguments' leaves returning the leaves of its
    outputs, so that any pytree (dataclasses with static fields, optimiser states) passes; the
    outputs' structure is kept beside it."""
    leaves, in_tree = jax.tree.flatten(args)
    path = _program_path(name, key, signature)
    kept = _read(path)
    if kept is None:
        trees: list = []

        def flat(*xs):
            out_leaves, out_tree = jax.tree.flatten(fn(*jax.tree.unflatten(in_tree, xs)))
            trees.append(out_tree)
            return out_leaves

        exported = jax.export.export(jax.jit(flat))(*leaves)
        kept = exported, trees[0]
        try:
            _keep(path, pickle.dumps((bytes(exported.serialize()), trees[0])))
        except Exception:  # noqa: BLE001 - flatbuffers missing, or a structure pickle cannot write: keep nothing
            pass
    exported, out_tree = kept
    call = jax.jit(exported.call)

    def run(*a):
        return jax.tree.unflatten(out_tree, call(*jax.tree.leaves(a)))

    return run


def _keep(path: Path, blob: bytes | bytearray) -> None:
    """Write ``blob`` to ``path`` whole or not at all (also with two processes at once); a folder
    that cannot be written means the program is simply not kept."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
        tmp = None
    except OSError:
        pass
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def cached_jit(name: str, fn: Callable, key: Any) -> Callable:
    """``jax.jit(fn)``, with its traced program kept between processes in the program cache.

    **Arguments:** ``name``, a file-name-safe label; ``fn``, a function of pytrees of arrays
    returning a pytree of arrays (the structures, with their static fields, are part of the
    signature and kept with the program); ``key``, a pytree of every value ``fn`` closes over, or
    of the values they are all computed from (arrays hashed by content, other leaves by ``repr``).

    **Returns:** a function of the same arguments. Without a program cache it is ``jax.jit(fn)``;
    with one, each new argument signature loads the program kept for it (or traces, keeps and runs
    it), so a second process runs the same compiled code without tracing ``fn``.
    """
    if _DIR is None:
        return jax.jit(fn)
    programs: dict[str, Callable] = {}

    def call(*args):
        # committed to one device, so that a committed and an uncommitted argument (the first
        # iterate and the later ones) run the same compiled program instead of compiling twice
        args = jax.device_put(args, jax.devices()[0])
        sig = _signature(args)
        if sig not in programs:
            programs[sig] = _load_or_export(name, fn, key, args, sig)
        return programs[sig](*args)

    return call
