"""Artifact I/O: every file a run writes goes through :func:`atomic_write`, and run directories through
:func:`prepare_run_dir`.

* **Atomic**: the bytes go to a temporary file in the same directory, are flushed to disk, then renamed over the
  target (``os.replace``, atomic on POSIX and Windows). A run killed mid-write leaves the previous file (or none),
  never a truncated one. Readers never see a half-written ``last.pt``, ``history.json`` or ``config.yaml``.
* **Valid JSON**: :func:`save_json` writes NaN and infinity as ``null`` (JSON has no NaN), and refuses anything
  else that is not JSON.
* **Safe checkpoints**: :func:`load_torch` uses ``torch.load(weights_only=True)``, so a foreign file cannot run
  code; checkpoints hold tensors, numbers, strings, lists and dicts only.
* **No overwriting**: :func:`prepare_run_dir` refuses a non-empty directory unless told to overwrite (or to
  resume from it).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

import torch

_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write(path: str | Path, write: Callable, binary: bool = True) -> Path:
    """Write ``path`` atomically: ``write(f)`` fills a temporary file in the same directory (or ``write(name)``
    when it takes a file name, see ``save_figure``), which then replaces ``path``. Creates parent directories."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; artifacts get the usual permissions
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_file(path: str | Path, write_to: Callable[[str], None]) -> Path:
    """For writers that want a file *name* (cv2.VideoWriter, savefig with a format from the suffix): ``write_to``
    writes a temporary name with the same suffix, which then replaces ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        write_to(tmp)
        if not os.path.getsize(tmp):
            raise OSError(f"writing {path} produced an empty file")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def save_torch(obj, path: str | Path) -> Path:
    return atomic_write(path, lambda f: torch.save(obj, f))


def load_torch(path: str | Path, what: str = "checkpoint"):
    """``torch.load(weights_only=True)`` on the CPU, with errors that name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise RuntimeError(f"{what} {path} is unreadable, corrupt or not a plain-weights file "
                           f"(loaded with weights_only=True): {err}") from err


def json_safe(obj):
    """``obj`` with NaN/inf floats replaced by None (JSON null), tuples by lists, numpy/torch scalars by
    Python numbers."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy / torch scalars and arrays
        return json_safe(obj.tolist())
    if hasattr(obj, "item"):
        return json_safe(obj.item())
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable: {obj!r}")


def dumps_json(obj, indent: int | None = 1) -> str:
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def save_json(obj, path: str | Path, indent: int | None = 1) -> Path:
    """Valid JSON (NaN and infinity become null), written atomically."""
    text = dumps_json(obj, indent)
    return atomic_write(path, lambda f: f.write(text), binary=False)


def load_json_or_none(path: str | Path):
    """The JSON in ``path``, or None when the file is missing or not valid JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def save_text(text: str, path: str | Path) -> Path:
    return atomic_write(path, lambda f: f.write(text), binary=False)


def save_yaml(cfg, path: str | Path) -> Path:
    """An OmegaConf node or a plain dict as YAML (resolved), written atomically."""
    from omegaconf import OmegaConf

    node = cfg if OmegaConf.is_config(cfg) else OmegaConf.create(cfg)
    return save_text(OmegaConf.to_yaml(node, resolve=True), path)


def save_figure(fig, path: str | Path, **savefig_kwargs) -> Path:
    """A matplotlib figure (PNG, or the format of the suffix), written atomically."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    return atomic_write(path, lambda f: fig.savefig(f, format=fmt, **savefig_kwargs))


def check_run_dir(path: str | Path, resume: bool = False, overwrite: bool = False, resume_file: str = "last.pt",
                  what: str = "checkpoint.dir") -> Path:
    """Check the directory a run will write to, before anything is built or written (it changes nothing).

    * ``resume``: it must hold ``resume_file``; the run continues there.
    * otherwise it must be missing or empty, unless ``overwrite`` (then :func:`prepare_run_dir` empties it).
    """
    path = Path(path)
    if resume:
        if not (path / resume_file).is_file():
            raise FileNotFoundError(f"{what}={str(path)!r} has no {resume_file} to resume from "
                                    f"(resume=true continues a run in its own directory: pass {what}=<that run>)")
        return path
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} must be a directory, got the file {str(path)!r}")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise FileExistsError(
            f"{what}={str(path)!r} is not empty: a new run never replaces another run's files. Pick a new "
            "directory, resume that run (resume=true), or replace it (overwrite=true)")
    return path


def prepare_run_dir(path: str | Path, resume: bool = False, overwrite: bool = False, resume_file: str = "last.pt",
                    what: str = "checkpoint.dir") -> Path:
    """:func:`check_run_dir`, then create the directory; with ``overwrite`` (and not ``resume``) the previous
    contents are deleted first, so no stale file (a ``training_curve.png`` of an older run) survives beside the
    new ones. Call it once the run has started (everything built), so a run that fails to start deletes nothing."""
    path = check_run_dir(path, resume, overwrite, resume_file, what)
    if not resume and path.is_dir():
        for child in path.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    path.mkdir(parents=True, exist_ok=True)
    return path
