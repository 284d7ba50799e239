"""Small file helpers shared by all readers and writers: atomic output, safe JSON, hashing."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lbl.errors import FormatError, LblError

#: Characters of the target's name kept in a temporary's name (names stay below 255 bytes).
_TMP_NAME_CHARS = 60


def check_output(path: Path | str, *, directory: bool = False) -> Path:
    """Refuse an output location that cannot be written safely, before any work is done.

    Raises:
        FormatError: the name is longer than the file system takes (255 bytes, usually); the
            parent is missing or not a folder; the output exists and is a folder
            (for a file output), a file (for a folder output), or neither a regular file nor a
            folder (a device, a FIFO, a socket: an atomic rename would replace it).
    """
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    longest = os.pathconf(parent, "PC_NAME_MAX") if parent.is_dir() else 255
    if len(os.fsencode(target.name)) > longest:
        raise FormatError(
            f"file name of {len(os.fsencode(target.name))} bytes: the file system takes at "
            f"most {longest}",
            where=str(target)[:80] + "…",
        )
    if not parent.exists():
        raise FormatError("output folder does not exist", where=str(parent))
    if not parent.is_dir():
        raise FormatError("the output's folder is a file", where=str(parent))
    if target.exists() or target.is_symlink():
        if target.is_dir() and not directory:
            raise FormatError("output is an existing folder, not a file", where=str(target))
        if directory and not target.is_dir():
            raise FormatError("output is an existing file, not a folder", where=str(target))
        if not (target.is_dir() or target.is_file()):
            raise FormatError(
                "output exists and is not a regular file (a device, FIFO or socket): "
                "refusing to replace it",
                where=str(target),
            )
    return target


def refuse_special(path: Path, what: str, error: type[LblError] = FormatError) -> None:
    """Refuse a ``path`` that exists but is no regular file: a folder where ``what`` (a map
    file, a vehicle config, a table) is expected, or a FIFO, device or socket (a FIFO would
    block for ever, a device never end). One line, ``error`` (FormatError by default)."""
    if path.is_dir():
        raise error(f"is a folder, not {what}", where=str(path))
    if path.exists() and not path.is_file():
        raise error(f"not a regular file (a device, FIFO or socket), not {what}", where=str(path))


def check_input(path: Path | str) -> Path:
    """Refuse an input that is neither a regular file nor a folder (a FIFO would block for
    ever, a device never end).

    Raises:
        FormatError: it is missing or not a regular file or folder.
    """
    p = Path(path)
    if not p.exists():
        raise FormatError("no such file or folder", where=str(p))
    if not (p.is_file() or p.is_dir()):
        raise FormatError("not a regular file or folder (a device, FIFO or socket)", where=str(p))
    return p


@contextlib.contextmanager
def atomic_path(path: Path | str, *, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; rename it onto ``path`` only if the block succeeds.

    A failing write therefore never leaves a half-written output (and never destroys an older
    file of the same name). The temporary's name holds the writer's process id: temporaries
    of a writer that died without cleaning up (``kill -9``) are removed by the next write of
    the same output (:func:`_sweep`). With ``directory=True`` the temporary is a directory
    that replaces a directory at ``path``: the old one is first renamed aside and removed only
    once the new one is in place, so that an interruption leaves one of them whole. An output
    that exists and is not a regular file (a device, a FIFO) is refused, never replaced
    (:func:`check_output`).

    Raises:
        FormatError: the output location cannot be written (:func:`check_output`).
    """
    target = check_output(path, directory=directory)
    if _own_temporary(target):  # a writer inside atomic_set: the set renames it
        yield target
        return
    parent = target.parent if str(target.parent) else Path(".")
    _sweep(parent, target.name)
    prefix = f".{target.name[:_TMP_NAME_CHARS]}.tmp{os.getpid()}-"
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
    aside: Path | None = None
    try:
        yield tmp
        if tmp.exists():  # mkstemp/mkdtemp create owner-only entries: honour the umask
            os.chmod(tmp, (0o777 if tmp.is_dir() else 0o666) & ~_umask())
        check_output(target, directory=directory)  # it may have changed meanwhile
        if directory and target.is_dir():
            aside = Path(
                tempfile.mkdtemp(
                    prefix=f".{target.name[:_TMP_NAME_CHARS]}.old{os.getpid()}-", dir=parent
                )
            )
            os.replace(target, aside / target.name)
            try:
                os.replace(tmp, target)
            except OSError:
                os.replace(aside / target.name, target)  # the old one back
                raise
        else:
            os.replace(tmp, target)
    finally:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)


@contextlib.contextmanager
def atomic_set(*paths: Path | None) -> Iterator[tuple[Path | None, ...]]:
    """Temporaries for outputs that belong together (poses, their track and report; a map and
    its report): each writer writes its temporary, and only once every one of them succeeded
    are they renamed onto their targets, one right after the other — a failing writer (or a
    kill) leaves every target as it was. ``None`` stands for an output not asked for.

    A CSV's sidecar (``NAME.csv.meta.json``), which its writer puts beside the temporary, goes
    with it: renamed just before the CSV. Every target is checked before the block runs.

    Raises:
        FormatError: an output location cannot be written (:func:`check_output`).
    """
    with contextlib.ExitStack() as stack:
        tmps: list[Path | None] = []
        sides: list[tuple[Path, Path]] = []
        for p in paths:
            tmp = None if p is None else stack.enter_context(atomic_path(p))
            tmps.append(tmp)
            if p is not None and tmp is not None and Path(p).suffix.lower() == ".csv":
                sides.append((sidecar_path(tmp), check_output(sidecar_path(p))))
        try:
            yield tuple(tmps)
            for written_side, target_side in sides:  # before any target is renamed
                if written_side.exists():
                    os.replace(written_side, target_side)
        finally:
            for written_side, _ in sides:
                with contextlib.suppress(OSError):
                    written_side.unlink()


def _own_temporary(path: Path) -> bool:
    """Whether ``path`` is a temporary of this process (:func:`atomic_path`'s naming, or a
    sidecar beside one): written in place, since whoever made it renames it."""
    return path.name.startswith(".") and f".tmp{os.getpid()}-" in path.name


def _sweep(parent: Path, name: str) -> None:
    """Remove the temporaries (and renamed-aside folders) of ``name`` left in ``parent`` by
    writers that no longer run (a ``kill -9``; the live ones of other processes stay)."""
    stem = f".{name[:_TMP_NAME_CHARS]}."
    try:
        entries = [p for p in parent.iterdir() if p.name.startswith(stem)]
    except OSError:
        return
    for p in entries:
        rest = p.name[len(stem) :]
        for tag in ("tmp", "old"):
            pid = rest[len(tag) :].split("-", 1)[0] if rest.startswith(tag) else ""
            if pid.isdigit() and not _alive(int(pid)):
                if p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        p.unlink()


def _alive(pid: int) -> bool:
    """Whether a process of that id runs (here: os.kill with signal 0)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def csv_problem(exc: BaseException, path: Path | str) -> tuple[str, str]:
    """(message, where) for an error of pandas' CSV parser: its "Error tokenizing data. C
    error: Expected 3 fields in line 5, saw 4" as "line 5 has 4 fields, the header 3" at
    ``path:5``; any other error's first line at ``path``."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", text)
    if m:
        want, line, got = m.groups()
        return f"line {line} has {got} fields, the header {want}", f"{path}:{line}"
    return text, str(path)


def sidecar_path(path: Path | str) -> Path:
    """The metadata sidecar of a CSV (a map or a pose track): ``NAME.csv.meta.json``."""
    p = Path(path)
    return p.with_name(p.name + ".meta.json")


def write_csv_with_sidecar(
    path: Path | str,
    text: str,
    doc: dict[str, Any],
    *,
    sort_keys: bool = False,
    ensure_ascii: bool = False,
) -> None:
    """A CSV and its sidecar ``NAME.csv.meta.json`` (``doc`` plus ``csv_sha256``, the CSV's
    sha256), each atomically, the sidecar first. Two files cannot be renamed into place as one:
    the hash lets a reader tell a pair a kill left half old, half new, or a CSV edited since
    (:func:`sidecar_is_stale`)."""
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    side = json.dumps(
        {**doc, "csv_sha256": digest}, indent=2, ensure_ascii=ensure_ascii, sort_keys=sort_keys
    )
    with atomic_path(sidecar_path(path)) as tmp:
        tmp.write_text(side + "\n", encoding="utf-8")
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def sidecar_is_stale(path: Path | str, doc: Any) -> bool:
    """Whether a sidecar's ``doc`` records the sha256 of another CSV than ``path``'s (one
    without a ``csv_sha256`` is taken as it is)."""
    want = doc.get("csv_sha256") if isinstance(doc, dict) else None
    return isinstance(want, str) and want != sha256_file(path)


def sha256_file(path: Path | str, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


#: The range of the int64 columns every id and stamp ends up in.
_INT64 = (-(2**63), 2**63 - 1)


def json_loads(data: str | bytes) -> Any:
    """:func:`json.loads` for untrusted files: integers beyond int64 (ids, stamps) and nesting
    deeper than the interpreter can follow raise :class:`json.JSONDecodeError` — which every
    reader already turns into a one-line error — instead of an OverflowError later or a
    RecursionError now.

    >>> json_loads('{"a": [1, 2]}')
    {'a': [1, 2]}
    >>> json_loads("[" * 100_000 + "]" * 100_000)
    Traceback (most recent call last):
    json.decoder.JSONDecodeError: nested too deeply: line 1 column 1 (char 0)
    """

    def parse_int(text: str) -> int:
        try:
            value = int(text)
        except ValueError:  # more digits than Python converts
            raise json.JSONDecodeError("integer too long", "", 0) from None
        if not _INT64[0] <= value <= _INT64[1]:
            raise json.JSONDecodeError(f"integer {text[:24]} beyond the 64-bit range", "", 0)
        return value

    try:
        return json.loads(data, parse_int=parse_int)
    except RecursionError:
        raise json.JSONDecodeError("nested too deeply", "", 0) from None


def refuse_cut_csv(path: Path | str, error: type[LblError] = FormatError) -> None:
    """Refuse a CSV file with a record of fewer fields than its header, naming its line: a
    file cut off in the middle of a line (a copy that ran out of disk, a download cut short)
    ends in such a record, and pandas fills its missing fields with nothing, so the cut would
    otherwise pass unnoticed. Lines count from 1 (the header); a record whose quoted field
    spans lines is named by its first line."""
    import csv

    with Path(path).open(encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return
        line = reader.line_num
        for row in reader:
            if row and len(row) < len(header):
                raise error(
                    f"a row of {len(row)} fields where the header has {len(header)}: a "
                    "cut-off file?",
                    where=f"{path}:{line + 1}",
                )
            line = reader.line_num
