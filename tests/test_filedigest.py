"""The per-process SHA-256 cache: right digests, each unchanged file hashed once, hashing ahead on threads."""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import threading
import time
from concurrent.futures import Future

import pytest

from labstand import filedigest


@pytest.fixture
def counted(monkeypatch):
    """Count (and slow down) the real hashing, so that a cache hit and a wait are visible."""
    calls: list[str] = []
    real = filedigest.file_sha256

    def slow(path):
        calls.append(os.fspath(path))
        time.sleep(0.05)
        return real(path)

    monkeypatch.setattr(filedigest, "file_sha256", slow)
    return calls


def test_the_digest_is_sha256_and_a_rewritten_file_is_hashed_again(tmp_path, counted):
    path = tmp_path / "a.bin"
    path.write_bytes(b"x" * 3_000_000)
    assert filedigest.sha256(path) == hashlib.sha256(b"x" * 3_000_000).hexdigest()
    assert filedigest.sha256(path) == hashlib.sha256(b"x" * 3_000_000).hexdigest()
    assert len(counted) == 1
    path.write_bytes(b"y" * 3_000_000)           # same size: the ctime and mtime still change
    assert filedigest.sha256(path) == hashlib.sha256(b"y" * 3_000_000).hexdigest()
    assert len(counted) == 2


def test_a_file_hashed_ahead_is_waited_for_not_hashed_twice(tmp_path, counted):
    paths = [tmp_path / f"{k}.bin" for k in range(6)]
    for k, path in enumerate(paths):
        path.write_bytes(bytes([k]) * 100_000)
    filedigest.hash_ahead(paths + [tmp_path / "missing.bin"])   # an unreadable one is left for the caller
    results: dict[int, str] = {}

    def ask(k: int) -> None:
        results[k] = filedigest.sha256(paths[k])

    askers = [threading.Thread(target=ask, args=(k % 6,)) for k in range(12)]
    for t in askers:
        t.start()
    for t in askers:
        t.join(10)
    assert {k: results[k] for k in range(6)} == {k: hashlib.sha256(bytes([k]) * 100_000).hexdigest() for k in range(6)}
    assert sorted(counted) == sorted(os.fspath(p) for p in paths)      # each once, by whichever thread came first
    with pytest.raises(OSError):
        filedigest.sha256(tmp_path / "missing.bin")


def test_a_written_file_is_remembered(tmp_path, counted):
    path = tmp_path / "w.bin"
    path.write_bytes(b"abc")
    filedigest.remember(path, "0" * 64)
    assert filedigest.sha256(path) == "0" * 64 and counted == []


def _digest_in_child(path, queue) -> None:
    queue.put(filedigest.sha256(path))


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="needs fork")
def test_a_forked_child_does_not_wait_for_a_hash_its_parent_was_making(tmp_path):
    path = tmp_path / "f.bin"
    path.write_bytes(b"z" * 1000)
    # the parent is "hashing" this file on a thread that the child will not have
    filedigest._pending[filedigest.stamp(path)] = Future()
    try:
        ctx = multiprocessing.get_context("fork")
        queue = ctx.Queue()
        child = ctx.Process(target=_digest_in_child, args=(path, queue))
        child.start()
        child.join(20)
        assert child.exitcode == 0
        assert queue.get(timeout=5) == hashlib.sha256(b"z" * 1000).hexdigest()
    finally:
        filedigest._pending.pop(filedigest.stamp(path), None)


def test_hashing_an_archive_ahead_ignores_what_is_not_one(tmp_path):
    filedigest.hash_archive_ahead(tmp_path / "nothing")
    filedigest.hash_archive_ahead(tmp_path)
    (tmp_path / "blocks").write_text("not a folder")
    filedigest.hash_archive_ahead(tmp_path)


def test_a_campaign_task_hashes_when_asked_not_on_threads(tmp_path, monkeypatch):
    from labstand.blas import helper_threads, one_core_per_task

    path = tmp_path / "t.bin"
    path.write_bytes(b"t" * 1000)

    def no_thread(*args, **kwargs):
        raise AssertionError("a campaign task started a hashing thread")

    monkeypatch.setattr(filedigest.threading, "Thread", no_thread)
    with one_core_per_task():
        assert helper_threads() == 1
        filedigest.hash_ahead([path])
        assert filedigest.sha256(path) == hashlib.sha256(b"t" * 1000).hexdigest()
    assert helper_threads() >= 1
