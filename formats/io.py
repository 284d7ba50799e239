"""Small file helpers shared by all writers: atomic output, hashing."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from lbl.errors import FormatError


@contextlib.contextmanager
def atomic_path(path: Path | str, *, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; rename it onto ``path`` only if the block succeeds.

    A failing write therefore never leaves a half-written output (and never destroys an older
    file of the same name). With ``directory=True`` the temporary is a directory that replaces a
    directory at ``path``.

    Raises:
        FormatError: the parent folder does not exist or is not writable.
    """
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise FormatError("output folder does not exist", where=str(parent))
    prefix = f".{target.name}.tmp-"
    try:
        if directory:
            tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
        else:
            fd, name = tempfile.mkstemp(prefix=prefix, dir=parent, suffix=target.suffix)
            os.close(fd)
            tmp = Path(name)
            tmp.unlink()
    except OSError as exc:
        raise FormatError(f"cannot write here: {exc.strerror}", where=str(parent)) from None
    try:
        yield tmp
        if tmp.exists():  # mkstemp/mkdtemp create owner-only entries: honour the umask
            os.chmod(tmp, (0o777 if tmp.is_dir() else 0o666) & ~_umask())
        if directory and target.is_dir():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def sha256_file(path: Path | str, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()
