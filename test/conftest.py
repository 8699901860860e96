"""
Fixtures of every test: a small or read-only file system for a child process.

``tmpfs_run(command, mount, options)`` runs a command in a user and mount namespace of its own
(``unshare -rm``) with a fresh tmpfs mounted on ``mount`` (``size=256k`` for a full disk, ``ro``
for a folder that cannot be written), so a real ENOSPC or EROFS meets the real process; the
namespace (and the tmpfs) ends with the command, so what the command left there is listed, and
optionally copied out, before it ends.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import shutil
import subprocess

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
_SCRIPT = ('mount -t tmpfs -o "$TMPFS_OPTIONS" tmpfs "$TMPFS_MOUNT" || exit 99; "$@"; rc=$?; '
           'ls -A "$TMPFS_MOUNT" > "$TMPFS_LISTING"; '
           'if [ -n "$TMPFS_COPY" ]; then cp -a "$TMPFS_MOUNT/." "$TMPFS_COPY"; fi; exit $rc')


@dataclass
class TmpfsResult:
    """What the command did, and what it left on the tmpfs (names, hidden ones included)."""

    returncode: int
    stdout: str
    stderr: str
    left: list[str]

    def error_lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if 'error' in line]


def child_environment(**extra: str) -> dict[str, str]:
    """The environment of a child process: this tree first on the path."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(PROJECT_ROOT),
                                                      env.get('PYTHONPATH')]))
    env.update(extra)
    return env


@pytest.fixture
def tmpfs_run(tmp_path):
    """Run a command with a tmpfs of its own on a folder; a TmpfsResult."""
    if shutil.which('unshare') is None:
        pytest.skip('needs unshare (util-linux) for a file system of its own')

    def run(command: list[str], mount: Path, options: str = 'size=256k',
            copy_to: Path | None = None, env: dict[str, str] | None = None,
            timeout_s: float = 300.0) -> TmpfsResult:
        mount.mkdir(parents=True, exist_ok=True)
        listing = tmp_path / f'.tmpfs-listing-{mount.name}'
        if copy_to is not None:
            copy_to.mkdir(parents=True, exist_ok=True)
        variables = dict(TMPFS_OPTIONS=options, TMPFS_MOUNT=str(mount),
                         TMPFS_LISTING=str(listing), TMPFS_COPY=str(copy_to or ''))
        result = subprocess.run(['unshare', '-rm', 'sh', '-c', _SCRIPT, 'tmpfs', *command],
                                capture_output=True, text=True, timeout=timeout_s,
                                cwd=PROJECT_ROOT, env={**child_environment(**variables),
                                                       **(env or {})})
        if result.returncode == 99:
            pytest.skip(f'cannot mount a tmpfs in a user namespace here: {result.stderr}')
        left = listing.read_text().split() if listing.exists() else []
        return TmpfsResult(result.returncode, result.stdout, result.stderr, left)

    return run


@pytest.fixture
def child_env() -> dict[str, str]:
    """The environment of a tool run as a child process: this tree first on the path."""
    return child_environment()
