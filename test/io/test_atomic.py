"""
Outputs that appear complete or not at all (``io.atomic``).

``atomic_path``: a file or a folder appears under the target name only when its block ends
normally; an exception, a block that writes nothing, a full disk or a target that exists (or
appears meanwhile) leave no output and no staging folder; a process killed outright leaves only
the hidden staging folder, and a rerun works. ``replace_file``: a small file replaced whole, the
old one intact when writing or renaming fails. The fsync helpers on files, folders and trees.
"""

import os
from pathlib import Path
import subprocess
import sys

import pytest

from riss_kfpci.io.atomic import atomic_path, fsync_path, fsync_tree, replace_file, STAGING_SUFFIX


def listing(folder: Path) -> list[str]:
    """Every name in a folder, hidden ones included."""
    return sorted(os.listdir(folder))


def tree(root: Path) -> dict[str, bytes | str | None]:
    """Relative path -> contents (None: a folder; a link: where it points) under root."""
    return {str(p.relative_to(root)): (os.readlink(p) if p.is_symlink() else
                                       None if p.is_dir() else p.read_bytes())
            for p in sorted(root.rglob('*'))}


class Stop(Exception):
    """Raised inside a block to abandon it."""


def test_a_file_appears_under_the_target_name_only_when_the_block_ends(tmp_path):
    """Inside the block only a hidden staging folder beside the target; after it, the file."""
    target = tmp_path / 'params.yaml'
    with atomic_path(target) as staging:
        assert staging.name == 'params.yaml'
        assert staging.parent.parent == tmp_path
        assert staging.parent.name.startswith('.params.yaml.')
        assert staging.parent.name.endswith(STAGING_SUFFIX)
        staging.write_text('a: 1\n')
        assert not target.exists()
        assert listing(tmp_path) == [staging.parent.name]
    assert target.read_text() == 'a: 1\n'
    assert listing(tmp_path) == ['params.yaml']


def test_a_folder_is_published_with_its_whole_tree(tmp_path):
    """A folder written in the block appears with every file and subfolder, nothing else."""
    target = tmp_path / 'report'
    with atomic_path(str(target)) as staging:  # a str target too
        (staging / 'images').mkdir(parents=True)
        (staging / 'report.md').write_text('# report\n')
        (staging / 'images' / 'allan.png').write_bytes(b'\x89PNG')
    assert tree(target) == {'images': None, 'images/allan.png': b'\x89PNG',
                            'report.md': b'# report\n'}
    assert listing(tmp_path) == ['report']


@pytest.mark.parametrize('error', [Stop, KeyboardInterrupt])
def test_an_exception_in_the_block_leaves_nothing(tmp_path, error):
    """The exception (KeyboardInterrupt too) passes through; no target, no staging folder."""
    with pytest.raises(error):
        with atomic_path(tmp_path / 'out') as staging:
            staging.mkdir()
            (staging / 'half.md').write_text('half')
            raise error()
    assert listing(tmp_path) == []


def test_a_block_that_writes_nothing_is_an_error(tmp_path):
    """Nothing at the staging path: FileNotFoundError naming the target; nothing left."""
    target = tmp_path / 'out.yaml'
    with pytest.raises(FileNotFoundError, match=f'nothing was written for {target}$'):
        with atomic_path(target):
            pass
    assert listing(tmp_path) == []


def make_file(path: Path) -> None:
    path.write_text('keep\n')


def make_folder(path: Path) -> None:
    path.mkdir()
    (path / 'old.md').write_text('keep\n')


def make_empty_folder(path: Path) -> None:
    path.mkdir()


def make_dangling_link(path: Path) -> None:
    path.symlink_to(path.with_name('nowhere'))


def make_link_to_empty_folder(path: Path) -> None:
    path.with_name('empty').mkdir()
    path.symlink_to(path.with_name('empty'))


@pytest.mark.parametrize('make, replace_empty_folder', [
    (make_file, False), (make_file, True), (make_folder, False), (make_folder, True),
    (make_empty_folder, False), (make_dangling_link, False), (make_dangling_link, True),
    (make_link_to_empty_folder, True)])
def test_an_existing_target_is_refused_before_anything_is_written(tmp_path, make,
                                                                  replace_empty_folder):
    """FileExistsError before the block runs; what was there is intact, no staging made."""
    target = tmp_path / 'out'
    make(target)
    before = listing(tmp_path), tree(tmp_path)
    entered = False
    with pytest.raises(FileExistsError, match=f'^{target} exists already; not overwriting$'):
        with atomic_path(target, replace_empty_folder=replace_empty_folder):
            entered = True
    assert not entered
    assert (listing(tmp_path), tree(tmp_path)) == before


def test_an_empty_folder_is_replaced_when_allowed(tmp_path):
    """With replace_empty_folder an empty folder made beforehand becomes the written one."""
    target = tmp_path / 'report'
    target.mkdir()
    with atomic_path(target, replace_empty_folder=True) as staging:
        staging.mkdir()
        (staging / 'report.md').write_text('new\n')
    assert tree(target) == {'report.md': b'new\n'}
    assert listing(tmp_path) == ['report']


def test_a_file_never_replaces_an_empty_folder(tmp_path):
    """A file written for an empty folder target fails at the rename; the folder stays."""
    target = tmp_path / 'report'
    target.mkdir()
    with pytest.raises(IsADirectoryError):
        with atomic_path(target, replace_empty_folder=True) as staging:
            staging.write_text('a file\n')
    assert target.is_dir() and listing(target) == []
    assert listing(tmp_path) == ['report']


@pytest.mark.parametrize('replace_empty_folder', [False, True])
def test_a_target_that_appears_while_writing_is_kept(tmp_path, replace_empty_folder):
    """Someone else's output made during the block: FileExistsError, theirs intact, no staging."""
    target = tmp_path / 'report'
    with pytest.raises(FileExistsError,
                       match=f'^{target} appeared while writing it; not overwriting$'):
        with atomic_path(target, replace_empty_folder=replace_empty_folder) as staging:
            staging.mkdir()
            (staging / 'mine.md').write_text('mine\n')
            target.mkdir()
            (target / 'theirs.md').write_text('theirs\n')
    assert tree(target) == {'theirs.md': b'theirs\n'}
    assert listing(tmp_path) == ['report']


def test_a_missing_parent_folder_is_an_os_error(tmp_path):
    """The staging folder cannot be made: FileNotFoundError before the block; nothing made."""
    with pytest.raises(FileNotFoundError):
        with atomic_path(tmp_path / 'missing' / 'out.yaml'):
            pytest.fail('the block ran')
    assert listing(tmp_path) == []


def test_a_relative_target_stages_in_the_working_folder(tmp_path, monkeypatch):
    """A bare name: the staging folder in the working folder, the file published there."""
    monkeypatch.chdir(tmp_path)
    with atomic_path('out.yaml') as staging:
        assert staging.parent.resolve().parent == tmp_path.resolve()
        staging.write_text('a: 1\n')
    assert (tmp_path / 'out.yaml').read_text() == 'a: 1\n'
    assert listing(tmp_path) == ['out.yaml']


KILLED_WRITER = """
import os, signal, sys
from riss_kfpci.io.atomic import atomic_path
with atomic_path(sys.argv[1]) as staging:
    staging.write_text('half')
    os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_writer_leaves_only_a_hidden_staging_folder_and_a_rerun_works(tmp_path,
                                                                             child_env):
    """SIGKILL inside the block: no target, one hidden staging folder; a rerun publishes."""
    target = tmp_path / 'out.yaml'
    result = subprocess.run([sys.executable, '-c', KILLED_WRITER, str(target)],
                            capture_output=True, text=True, env=child_env, timeout=60)
    assert result.returncode == -9, result.stderr
    left = listing(tmp_path)
    assert len(left) == 1
    assert left[0].startswith('.out.yaml.') and left[0].endswith(STAGING_SUFFIX)
    assert (tmp_path / left[0] / 'out.yaml').read_text() == 'half'
    with atomic_path(target) as staging:
        staging.write_text('whole')
    assert target.read_text() == 'whole'
    assert listing(tmp_path) == sorted(left + ['out.yaml'])  # the stale staging is not ours


FULL_DISK_WRITER = """
import errno, sys
from pathlib import Path
from riss_kfpci.io.atomic import atomic_path
try:
    with atomic_path(Path(sys.argv[1]) / 'big.bin') as staging:
        staging.write_bytes(b'x' * 1_000_000)
except OSError as error:
    sys.exit(10 if error.errno == errno.ENOSPC else 11)
"""


def test_a_full_disk_leaves_nothing(tmp_path, tmpfs_run):
    """1 MB onto a 256 kB tmpfs: ENOSPC reaches the caller, the tmpfs is left empty."""
    disk = tmp_path / 'disk'
    result = tmpfs_run([sys.executable, '-c', FULL_DISK_WRITER, str(disk)], disk, 'size=256k')
    assert result.returncode == 10, result.stderr
    assert result.left == []


def test_replace_file_creates_then_replaces(tmp_path):
    """A new file, then new contents under the same name; no temporary left."""
    path = tmp_path / 'metadata.yaml'
    replace_file(path, b'version: 1\n')
    assert path.read_bytes() == b'version: 1\n'
    replace_file(path, b'version: 2\n')
    assert path.read_bytes() == b'version: 2\n'
    assert listing(tmp_path) == ['metadata.yaml']


def test_replace_file_failing_to_write_keeps_the_old_file(tmp_path):
    """The write fails (str, not bytes): the error passes, the old file whole, no temporary."""
    path = tmp_path / 'metadata.yaml'
    path.write_bytes(b'old\n')
    with pytest.raises(TypeError):
        replace_file(path, 'not bytes')  # type: ignore[arg-type]
    assert path.read_bytes() == b'old\n'
    assert listing(tmp_path) == ['metadata.yaml']


def test_replace_file_failing_to_rename_keeps_what_is_there(tmp_path):
    """A folder under the name: the rename fails, the folder is intact, no temporary."""
    path = tmp_path / 'metadata.yaml'
    path.mkdir()
    (path / 'inside').write_bytes(b'keep')
    with pytest.raises(IsADirectoryError):
        replace_file(path, b'new\n')
    assert tree(path) == {'inside': b'keep'}
    assert listing(tmp_path) == ['metadata.yaml']


def test_replace_file_in_a_missing_folder_is_an_os_error(tmp_path):
    """No folder: FileNotFoundError, nothing made."""
    with pytest.raises(FileNotFoundError):
        replace_file(tmp_path / 'missing' / 'metadata.yaml', b'x')
    assert listing(tmp_path) == []


FULL_DISK_REPLACER = """
import errno, sys
from pathlib import Path
from riss_kfpci.io.atomic import replace_file
path = Path(sys.argv[1]) / 'metadata.yaml'
replace_file(path, b'old: 1\\n')
try:
    replace_file(path, b'x' * 1_000_000)
except OSError as error:
    sys.stdout.write(errno.errorcode[error.errno] + '\\n')
sys.stdout.write(path.read_text())
"""


def test_replace_file_on_a_full_disk_keeps_the_old_file(tmp_path, tmpfs_run):
    """1 MB onto a 256 kB tmpfs: ENOSPC, the old contents intact, the temporary removed."""
    disk = tmp_path / 'disk'
    result = tmpfs_run([sys.executable, '-c', FULL_DISK_REPLACER, str(disk)], disk,
                       'size=256k')
    assert result.returncode == 0, result.stderr
    assert result.stdout == 'ENOSPC\nold: 1\n'
    assert result.left == ['metadata.yaml']


def test_the_fsync_helpers_take_files_folders_and_trees(tmp_path):
    """fsync_path on a file and a folder, fsync_tree on a tree and a file: contents unchanged."""
    root = tmp_path / 'tree'
    (root / 'a' / 'b').mkdir(parents=True)
    (root / 'top.txt').write_bytes(b'top')
    (root / 'a' / 'b' / 'deep.bin').write_bytes(bytes(range(256)))
    (root / 'a' / 'empty').mkdir()
    before = tree(root)
    fsync_path(root / 'top.txt')
    fsync_path(root / 'a')
    fsync_tree(root)
    fsync_tree(root / 'a' / 'b' / 'deep.bin')
    assert tree(root) == before


@pytest.mark.parametrize('helper', [fsync_path, fsync_tree])
def test_the_fsync_helpers_refuse_a_missing_path(tmp_path, helper):
    """A path that is not there: FileNotFoundError (nothing is flushed silently)."""
    with pytest.raises(FileNotFoundError):
        helper(tmp_path / 'missing')
