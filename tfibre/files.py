"""Atomic file writes: readers never see a partial summary, table or checkpoint."""

from __future__ import annotations

import json
import os
import tempfile


def check_writable(path: str) -> None:
    """OSError now, before a long run, if `path` cannot be written (a folder in the way, a
    file where a folder should be, no permission)."""
    target = os.path.abspath(path)
    if os.path.isdir(target):
        raise IsADirectoryError(21, "is a folder", path)
    folder = os.path.dirname(target)
    while not os.path.exists(folder):
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise NotADirectoryError(20, f"{folder} is not a folder", path)
    if not os.access(folder, os.W_OK):
        raise PermissionError(13, "permission denied", path)


def write_atomic(path: str, text: str) -> None:
    """Write `text` through a temporary file in the same folder, fsync it, then rename."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=".tmp-", dir=folder)
    try:
        os.chmod(temporary, 0o644)   # mkstemp makes it private
        with os.fdopen(handle, "w", encoding="utf-8", newline="") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


def replace_atomic(source: str, destination: str) -> None:
    """Move a finished file into place: fsync it, rename it over `destination`, fsync the folder."""
    with open(source, "rb+") as stream:
        os.fsync(stream.fileno())
    os.replace(source, destination)
    folder = os.open(os.path.dirname(os.path.abspath(destination)), os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)


def write_json_atomic(path: str, data: dict) -> None:
    """JSON (indent 2, trailing newline) through write_atomic."""
    write_atomic(path, json.dumps(data, indent=2) + "\n")
