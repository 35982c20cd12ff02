"""The store the case-study-2 tasks share: a directory or any fsspec URL. A task works in a local
scratch directory and puts its files into the store; every write is whole (a reader sees the old
file, none, or all of the new one).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Optional

from sfc_contract.outputs import atomic_file, staged_directory


class Store:
    """Artifacts and records under a directory or an fsspec URL (``file://``, ``s3://``, ...)."""

    def __init__(self, url: str):
        import fsspec
        from fsspec.implementations.local import LocalFileSystem

        self.url = str(url)
        self.fs, self.root = fsspec.core.url_to_fs(self.url)
        self.local = isinstance(self.fs, LocalFileSystem)
        self.root = self.root.rstrip("/") or "/"

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}"

    def exists(self, rel: str) -> bool:
        return self.fs.exists(self.path(rel))

    def read_json(self, rel: str) -> Optional[dict]:
        """The JSON document at ``rel``, None if there is none (or it is unreadable: not finished)."""
        try:
            with self.fs.open(self.path(rel), "rb") as fh:
                return json.loads(fh.read().decode())
        except (FileNotFoundError, ValueError, OSError):
            return None

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Write ``rel`` whole: a reader sees the old file, none, or all of the new one."""
        path = self.path(rel)
        if self.local:
            with atomic_file(path, force=True) as tmp:
                tmp.write_bytes(data)
        else:
            self.fs.pipe_file(path, data)

    def write_json(self, rel: str, doc: dict) -> None:
        self.write_bytes(rel, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())

    def put(self, local: str, rel: str) -> None:
        """Copy a local file or directory into the store at ``rel`` (replacing what is there)."""
        path = self.path(rel)
        if self.local and os.path.isdir(local):
            with staged_directory(path, force=True) as tmp:
                shutil.copytree(local, tmp, dirs_exist_ok=True)
        elif self.local:
            with atomic_file(path, force=True) as tmp:
                shutil.copyfile(local, tmp)
        elif os.path.isdir(local):
            self.fs.put(local.rstrip("/") + "/", path, recursive=True)
        else:
            self.fs.put_file(local, path)

    def local_copy(self, rel: str, scratch: str) -> str:
        """A local path of the store file ``rel`` (the file itself for a local store)."""
        if self.local:
            return self.path(rel)
        dst = os.path.join(scratch, os.path.basename(rel))
        self.fs.get_file(self.path(rel), dst)
        return dst

    def free_bytes(self) -> Optional[int]:
        """Free space where the store lives (None when the file system cannot tell)."""
        if not self.local:
            return None
        p = Path(self.root)
        while not p.exists() and p != p.parent:
            p = p.parent
        return shutil.disk_usage(p).free
