"""The allocator setting of ctp.memory: applied once, refused where there is no mallopt, set by
the command line unless turned off, and named in the provenance of what it timed."""

from __future__ import annotations

import ctypes

import pytest

from ctp import memory
from ctp.cli import main
from ctp.provenance import provenance


@pytest.fixture
def fresh(monkeypatch):
    monkeypatch.setattr(memory, "_kept", False)


def test_keep_freed_memory_sets_glibc_once(fresh, monkeypatch):
    calls = []

    class Libc:
        def __init__(self, name):
            self.mallopt = lambda param, value: calls.append((param, value)) or 1

    monkeypatch.setattr(ctypes, "CDLL", Libc)
    assert not memory.freed_memory_kept()
    assert memory.keep_freed_memory() and memory.freed_memory_kept()
    assert calls == [(-3, 32 * 1024 * 1024), (-1, 1024 * 1024 * 1024)]
    assert memory.keep_freed_memory() and len(calls) == 2  # set once per process


def test_keep_freed_memory_on_this_machine_s_c_library(fresh):
    import platform

    # glibc accepts both values; elsewhere (no mallopt, or musl's stub) nothing is kept
    glibc = platform.libc_ver()[0] == "glibc"
    assert memory.keep_freed_memory() is glibc and memory.freed_memory_kept() is glibc


def test_without_mallopt_nothing_is_kept(fresh, monkeypatch):
    def no_library(name):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(ctypes, "CDLL", no_library)
    assert memory.keep_freed_memory() is False and not memory.freed_memory_kept()


def test_a_refused_setting_is_not_reported_kept(fresh, monkeypatch):
    class Libc:
        def __init__(self, name):
            self.mallopt = lambda param, value: 0  # glibc's answer to a value out of range

    monkeypatch.setattr(ctypes, "CDLL", Libc)
    assert memory.keep_freed_memory() is False and not memory.freed_memory_kept()


@pytest.mark.parametrize("setting, called", [(None, True), ("1", True), ("0", False)])
def test_the_command_line_keeps_freed_memory_unless_told_not_to(
    capsys, monkeypatch, setting, called
):
    seen = []
    monkeypatch.setattr(memory, "keep_freed_memory", lambda: seen.append(True) or True)
    if setting is None:
        monkeypatch.delenv("CTP_KEEP_FREED_MEMORY", raising=False)
    else:
        monkeypatch.setenv("CTP_KEEP_FREED_MEMORY", setting)
    main(["envs"])
    assert "maze2d-umaze-v1" in capsys.readouterr().out
    assert seen == ([True] if called else [])


def test_provenance_names_the_kept_memory(fresh, monkeypatch):
    assert "malloc" not in provenance()
    monkeypatch.setattr(memory, "_kept", True)
    assert provenance()["malloc"] == "freed memory kept"
