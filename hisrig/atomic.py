"""Atomic file outputs: every file hisrig writes appears complete or not at all.

:func:`atomic_output` yields a temporary path in the target's folder (same file system, so the
final :func:`os.replace` is atomic); the target is replaced only when the writer finished without
an error, and a failure removes the temporary file and leaves any pre-existing target untouched.
:func:`check_output` is the check behind it, also used by writers that must keep their final name
while they write (recordings, so that a crash leaves the recoverable file under its own name):

* an existing output is refused unless ``force`` (nothing is overwritten without the user asking);
* an output that is one of the inputs (same device and inode, so also through a hard link or a
  symbolic link) is refused, with or without ``force``;
* a missing folder or a folder as the output is named in the error.

An existing output that is not a regular file (``/dev/null``, a FIFO) cannot be replaced by a
rename: it is written in place.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path

from hisrig.errors import HisrigError

PathLike = str | os.PathLike[str]


class OutputExistsError(HisrigError, FileExistsError):
    """The output exists and overwriting was not asked for (``--force``)."""


class OutputIsInputError(HisrigError, ValueError):
    """The output is one of the inputs (the same file, possibly through a link)."""


def same_file(a: PathLike, b: PathLike) -> bool:
    """True when ``a`` and ``b`` both exist and are the same file (device and inode)."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_output(
    path: PathLike,
    *,
    force: bool = False,
    inputs: Iterable[PathLike] = (),
    option: str = "output",
) -> Path:
    """Check that ``path`` may be written; returns it as a :class:`~pathlib.Path`.

    Parameters
    ----------
    path : str or path-like
        The output file.
    force : bool
        Allow replacing an existing regular file.
    inputs : iterable of path-like
        Files the command reads: the output must not be any of them.
    option : str
        How the output is named in messages (``--out``, ``OUT``...).

    Raises
    ------
    OutputIsInputError
        ``path`` is one of ``inputs`` (same device and inode).
    OutputExistsError
        ``path`` exists and ``force`` is false.
    HisrigError
        ``path`` is a folder, or its folder does not exist.
    """
    p = Path(path)
    for src in inputs:
        if same_file(p, src):
            raise OutputIsInputError(
                f"{option} {str(p)!r} is the input {str(src)!r} (the same file): write to another file"
            )
    if p.is_dir():
        raise HisrigError(f"{option} {str(p)!r} is a folder: expected a file name")
    parent = p.parent
    if not parent.is_dir():
        raise HisrigError(f"{option} {str(p)!r}: the folder {str(parent)!r} does not exist")
    if p.exists() and _is_regular(p) and not force:
        raise OutputExistsError(f"{option} {str(p)!r} exists: pass --force to overwrite it")
    return p


def _is_regular(p: Path) -> bool:
    try:
        return stat.S_ISREG(os.stat(p).st_mode)
    except OSError:
        return False


def _temp_name(p: Path) -> Path:
    """A hidden sibling of ``p`` that keeps its format suffix (``.blf``, ``.asc.gz``)."""
    suffixes = [s.lower() for s in p.suffixes]
    keep = "".join(p.suffixes[-2:]) if len(suffixes) > 1 and suffixes[-1] == ".gz" else p.suffix
    return p.with_name(f".{p.name}.tmp-{secrets.token_hex(4)}{keep}")


@contextlib.contextmanager
def atomic_output(
    path: PathLike,
    *,
    force: bool = False,
    inputs: Iterable[PathLike] = (),
    option: str = "output",
) -> Iterator[Path]:
    """Write ``path`` atomically: yields the temporary path to write, renamed into place on success.

    Parameters are those of :func:`check_output` (checked before anything is written).  The
    temporary file is flushed to disk before the rename; on any exception it is removed and a
    pre-existing ``path`` keeps its content.
    """
    p = check_output(path, force=force, inputs=inputs, option=option)
    in_place = p.exists() and not _is_regular(p)  # a device or FIFO: no rename possible
    tmp = p if in_place else _temp_name(p)
    try:
        yield tmp
        if in_place:
            return
        if not tmp.exists():
            raise HisrigError(f"{option} {str(p)!r}: nothing was written")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        if not force and p.exists():  # appeared while we wrote
            raise OutputExistsError(f"{option} {str(p)!r} appeared while writing: pass --force to overwrite it")
        os.replace(tmp, p)
    except OSError as err:
        if isinstance(err, HisrigError) or err.filename is not None:
            raise
        raise HisrigError(f"{option} {str(p)!r}: cannot write: {err.strerror or err}") from err
    finally:
        if not in_place:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


def replace_file(path: PathLike, data: bytes) -> None:
    """Replace ``path`` whole by ``data`` (bytes), atomically (:func:`atomic_output` with ``force``).

    For a program's own files (a report folder's pages and figures, a checkpoint), which it
    replaces whenever it writes them.
    """
    with atomic_output(path, force=True) as tmp:
        tmp.write_bytes(data)
