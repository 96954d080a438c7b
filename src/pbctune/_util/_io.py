"""Safe output: checks of an output folder before computing, atomic writes, and run manifests.

Every file a command writes goes through `atomic_write_text`, `atomic_write_bytes` or
`atomic_savefig`: the content is written to a temporary file in the same folder and moved
over the target with `os.replace`, so a reader (or an interrupted run) never sees half a file.
A command that writes several files finishes with `write_manifest` (run id, version, inputs,
files with their SHA-256): a folder whose manifest is missing or does not match its files
holds an incomplete run (`read_manifest`, `folder_state`).
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import tempfile
import uuid
from typing import Any, Callable, Iterable, Mapping

from .._errors import OutputError

__all__ = [
    "MANIFEST",
    "atomic_write_text",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_savefig",
    "check_output_dir",
    "new_run_id",
    "write_manifest",
    "read_manifest",
    "folder_state",
    "sha256_of",
]

#: File name of a run's manifest (written last).
MANIFEST = "manifest.json"


def new_run_id() -> str:
    """A fresh run id: UTC time stamp and 8 random hex digits, e.g. ``20250101T120000Z-1a2b3c4d``."""
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return f"{now}-{uuid.uuid4().hex[:8]}"


def _atomic(path: str | os.PathLike, write: Callable[[str], None]) -> str:
    """Call ``write(tmp)`` on a temporary path next to ``path``, then move it over ``path``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically (temporary file, then `os.replace`)."""

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())

    return _atomic(path, write)


def atomic_write_text(path: str | os.PathLike, text: str) -> str:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> str:
    """Write ``obj`` as indented JSON (no NaN: pass it through `jsonable` first) atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def atomic_savefig(fig: Any, path: str | os.PathLike, **kw: Any) -> str:
    """``fig.savefig(path, **kw)`` through a temporary file (the format is taken from ``path``)."""
    fmt = kw.pop("format", None) or os.path.splitext(os.fspath(path))[1].lstrip(".") or "png"
    return _atomic(path, lambda tmp: fig.savefig(tmp, format=fmt, **kw))


def check_output_dir(
    path: str | os.PathLike,
    what: str = "--out",
    *,
    outputs: Iterable[str] = (),
    force: bool = False,
    force_flag: str = "--force",
) -> str:
    """Check, before any computation, that ``path`` can receive the files ``outputs``.

    ``path`` must be a folder or a path whose nearest existing ancestor is a writable folder
    (it is created later, by the writer). Where one of ``outputs`` exists already, an earlier run
    would be replaced: allowed only with ``force``.

    Returns
    -------
    str
        ``path`` as a string.

    Raises
    ------
    OutputError
        ``path`` is an existing file, lies under a file, is not writable, or holds outputs of an
        earlier run and ``force`` is false.
    """
    if path is None or (isinstance(path, str) and not path.strip()):
        raise OutputError(f"{what}: expected a folder name; got {path!r}.")
    try:
        p = os.fspath(path)
    except TypeError:
        raise OutputError(f"{what}: expected a folder name; got {path!r}.") from None
    if os.path.exists(p) and not os.path.isdir(p):
        raise OutputError(f"{what}: {p!r} is an existing file, not a folder; give a folder name (e.g. results/).")
    probe = os.path.abspath(p)
    while not os.path.exists(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    if not os.path.isdir(probe):
        raise OutputError(
            f"{what}: cannot create {p!r}: {probe!r} is a file, not a folder; choose another output folder."
        )
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"{what}: {probe!r} is not writable, so {p!r} cannot be written; choose another folder.")
    if os.path.isdir(p):
        present = sorted(name for name in outputs if os.path.lexists(os.path.join(p, name)))
        if present and not force:
            shown = ", ".join(present[:4]) + (f" and {len(present) - 4} more" if len(present) > 4 else "")
            raise OutputError(
                f"{what}: {p!r} already holds {shown} from an earlier run; give {force_flag} to replace "
                f"them, or choose another folder."
            )
    return p


def sha256_of(path: str | os.PathLike) -> str:
    """SHA-256 hex digest of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_manifest(
    out_dir: str | os.PathLike,
    run_id: str,
    *,
    command: str,
    version: str,
    inputs: Mapping[str, Any],
    files: Iterable[str],
) -> str:
    """Write ``manifest.json`` (last, atomically): run id, version, inputs, files with size and SHA-256.

    ``files`` are the paths the files were written to (absolute, or relative to the current
    directory, as ``out_dir`` may be), each inside ``out_dir``; the manifest lists them by their
    names relative to ``out_dir``.
    """
    out_dir = os.fspath(out_dir)
    root = os.path.abspath(out_dir)
    entries = {}
    for f in files:
        full = os.path.abspath(f)
        name = os.path.relpath(full, root)
        if name == os.curdir or name.split(os.sep)[0] == os.pardir:
            raise ValueError(f"write_manifest: {f!r} is not a file inside {out_dir!r}")
        entries[name] = {"sha256": sha256_of(full), "bytes": os.path.getsize(full)}
    doc = {
        "run_id": run_id,
        "command": command,
        "version": version,
        "finished": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "inputs": dict(inputs),
        "files": entries,
        "complete": True,
    }
    return atomic_write_json(os.path.join(out_dir, MANIFEST), doc)


def read_manifest(out_dir: str | os.PathLike) -> dict | None:
    """The folder's manifest, or None where there is none or it cannot be read."""
    path = os.path.join(os.fspath(out_dir), MANIFEST)
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def folder_state(out_dir: str | os.PathLike, outputs: Iterable[str]) -> tuple[str, str]:
    """``(state, detail)`` of an output folder: ``"empty"``, ``"complete"`` or ``"incomplete"``.

    ``"complete"``: the manifest exists and every file it lists has its recorded checksum.
    ``"incomplete"``: some of ``outputs`` exist but the manifest is missing, unreadable, or does not
    match the files (an interrupted or mixed run); ``detail`` says which.
    """
    out_dir = os.fspath(out_dir)
    present = [n for n in outputs if n != MANIFEST and os.path.exists(os.path.join(out_dir, n))]
    man = read_manifest(out_dir)
    if man is None:
        if os.path.exists(os.path.join(out_dir, MANIFEST)):
            return "incomplete", f"{MANIFEST} cannot be read"
        if not present:
            return "empty", ""
        return "incomplete", f"{', '.join(present[:4])} present without {MANIFEST} (an interrupted run)"
    bad = []
    for name, entry in dict(man.get("files", {})).items():
        full = os.path.join(out_dir, name)
        if not os.path.exists(full):
            bad.append(f"{name} missing")
        elif sha256_of(full) != dict(entry).get("sha256"):
            bad.append(f"{name} changed")
    listed = set(dict(man.get("files", {})))
    extra = [n for n in present if n not in listed]
    if bad or extra or not man.get("complete"):
        parts = bad + [f"{n} not from run {man.get('run_id')}" for n in extra]
        return "incomplete", "; ".join(parts[:5]) or "manifest not marked complete"
    return "complete", str(man.get("run_id"))
