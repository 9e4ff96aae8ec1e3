"""Atomic writes: whole files only, with the mode open() would give them."""

import os

from quadjax.utils import atomic_write_bytes


def test_atomic_write_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = atomic_write_bytes(tmp_path / "sub" / "policy.npz", b"first")
    atomic_write_bytes(path, b"second")
    assert path.read_bytes() == b"second"
    assert os.listdir(path.parent) == ["policy.npz"]


def test_atomic_write_gives_the_mode_of_a_plain_open(tmp_path):
    """mkstemp makes 0600 files; an exported policy must be as readable as config.json."""
    plain = tmp_path / "plain.json"
    plain.write_text("{}")
    written = atomic_write_bytes(tmp_path / "policy.npz", b"x")
    assert written.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777
    old = os.umask(0o077)
    try:
        private = atomic_write_bytes(tmp_path / "private.npz", b"x")
    finally:
        os.umask(old)
    assert private.stat().st_mode & 0o777 == 0o600
