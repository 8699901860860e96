"""
Files and folders that appear complete or not at all: written under a temporary name, renamed.

``atomic_path(target)`` yields a path inside a hidden staging folder beside ``target``
(``.NAME.XXXX.partial``, same file system, so the final rename is atomic); when the block ends
normally the data are flushed to disk and the path is renamed to ``target``; when it raises
(an exception, KeyboardInterrupt, a full disk) the staging folder is removed. A process killed
outright leaves only the hidden staging folder, which never looks like the target, so a rerun
works. ``replace_file`` rewrites one small file (e.g. a bag's metadata.yaml) the same way.
"""

from contextlib import contextmanager
import os
from pathlib import Path
import shutil
import tempfile
from typing import Iterator

STAGING_SUFFIX = '.partial'


def fsync_path(path: Path) -> None:
    """Flush one file (or a folder's entries) to disk."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def fsync_tree(path: Path) -> None:
    """Flush a file, or every file and folder of a tree, to disk."""
    if path.is_dir():
        for entry in path.rglob('*'):
            fsync_path(entry)
    fsync_path(path)


def _occupied(target: Path, replace_empty_folder: bool) -> bool:
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        return True
    return target.is_dir() and (not replace_empty_folder or any(target.iterdir()))


@contextmanager
def atomic_path(target: Path | str, replace_empty_folder: bool = False) -> Iterator[Path]:
    """
    Yield a staging path for ``target`` (a file or a folder); publish it if the block succeeds.

    :param replace_empty_folder: an empty folder at ``target`` may be replaced (a report folder
        made beforehand); otherwise ``target`` must not exist.
    :raises FileExistsError: ``target`` exists (before or when publishing).
    :raises OSError: the parent folder is missing or not writable (from creating the staging
        folder), or writing fails.
    """
    target = Path(target)
    if _occupied(target, replace_empty_folder):
        raise FileExistsError(f'{target} exists already; not overwriting')
    staging = Path(tempfile.mkdtemp(prefix=f'.{target.name}.', suffix=STAGING_SUFFIX,
                                    dir=target.parent if str(target.parent) else '.'))
    try:
        inner = staging / target.name
        yield inner
        if not inner.exists():
            raise FileNotFoundError(f'nothing was written for {target}')
        fsync_tree(inner)
        if _occupied(target, replace_empty_folder):
            raise FileExistsError(f'{target} appeared while writing it; not overwriting')
        os.replace(inner, target)  # a folder replaces at most an empty folder
        fsync_path(target.parent)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def replace_file(path: Path, data: bytes) -> None:
    """Replace (or create) a small file atomically: temporary file, fsync, rename, fsync folder."""
    temporary = path.with_name(f'.{path.name}.tmp')
    try:
        with open(temporary, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    fsync_path(path.parent)
