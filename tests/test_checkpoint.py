"""vmr.checkpoint: atomic writes, clear load errors, config checks with an allow-list, the Ctrl-C guard."""

import os
import signal

import pytest
import torch

from vmr.checkpoint import (
    atomic_torch_save,
    atomic_write_text,
    check_config,
    config_differences,
    interrupt_guard,
    load_checkpoint,
)
from vmr.errors import CheckpointError


def test_save_and_load_round_trip(tmp_path):
    state = {"step": 3, "w": torch.arange(4.0), "history": [{"loss": 0.5}], "name": "x", "t": (1, 2)}
    path = atomic_torch_save(state, tmp_path / "sub" / "ck.pt")  # creates the folder
    assert path == tmp_path / "sub" / "ck.pt"
    got = load_checkpoint(path)
    assert got["step"] == 3 and got["history"] == [{"loss": 0.5}] and got["t"] == (1, 2)
    torch.testing.assert_close(got["w"], state["w"])
    assert os.listdir(tmp_path / "sub") == ["ck.pt"]


class _Unpicklable:
    def __reduce__(self):
        raise RuntimeError("cannot pickle this")


def test_failed_save_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = atomic_torch_save({"step": 1}, tmp_path / "ck.pt")
    with pytest.raises(RuntimeError, match="cannot pickle"):
        atomic_torch_save({"step": 2, "bad": _Unpicklable()}, path)
    assert load_checkpoint(path)["step"] == 1
    assert os.listdir(tmp_path) == ["ck.pt"]


def test_atomic_write_text(tmp_path):
    p = atomic_write_text(tmp_path / "a.json", "{\"é\": 1}")
    assert p.read_text(encoding="utf-8") == "{\"é\": 1}"


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(CheckpointError, match="cannot be read") as info:
        load_checkpoint(bad)
    assert str(bad) in str(info.value)
    truncated = tmp_path / "truncated.pt"
    good = atomic_torch_save({"w": torch.zeros(1000)}, tmp_path / "good.pt")
    truncated.write_bytes(good.read_bytes()[:500])
    with pytest.raises(CheckpointError, match="truncated.pt"):
        load_checkpoint(truncated)
    not_dict = atomic_torch_save([1, 2], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="holds a list"):
        load_checkpoint(not_dict)


def test_weights_only_refuses_arbitrary_objects(tmp_path):
    path = atomic_torch_save({"obj": _Plain()}, tmp_path / "obj.pt")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(path)
    assert isinstance(load_checkpoint(path, weights_only=False)["obj"], _Plain)


class _Plain:
    pass


def test_config_differences_and_allow_list():
    saved = {"steps": 100, "views": 8, "lr": 0.01, "old": 1}
    now = {"steps": 200, "views": 4, "lr": 0.01, "new": 2}
    assert config_differences(saved, now) == {"steps": (100, 200), "views": (8, 4), "new": ("<absent>", 2),
                                              "old": (1, "<absent>")}  # fmt: skip
    assert config_differences(saved, now, allow=("steps", "old", "new")) == {"views": (8, 4)}
    check_config({"steps": 1, "views": 8}, {"steps": 9, "views": 8}, allow=("steps",))  # only steps differ: fine
    with pytest.raises(CheckpointError) as info:
        check_config(saved, now, allow=("steps",), source="run/ck.pt")
    msg = str(info.value)
    assert msg.startswith("run/ck.pt was written with other settings")
    assert "views: checkpoint 8, now 4" in msg and "new: checkpoint '<absent>', now 2" in msg
    assert "steps:" not in msg.split("(only")[0] and "only steps may change" in msg


def test_interrupt_guard_defers_the_first_ctrl_c():
    before = signal.getsignal(signal.SIGINT)
    with interrupt_guard() as guard:
        guard.check()  # nothing yet
        os.kill(os.getpid(), signal.SIGINT)  # delivered to the main thread: handler runs, no exception
        assert guard.requested and not guard.forced
        with pytest.raises(KeyboardInterrupt):
            guard.check()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)  # the second one interrupts at once (the handler raises)
        assert guard.forced
    assert signal.getsignal(signal.SIGINT) is before


def test_interrupt_guard_defers_the_first_sigterm():
    before = signal.getsignal(signal.SIGTERM)
    with interrupt_guard() as guard:
        os.kill(os.getpid(), signal.SIGTERM)  # without the guard this would end the test process
        assert guard.requested and guard.signal == signal.SIGTERM and not guard.forced
        with pytest.raises(KeyboardInterrupt):
            guard.check()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
        assert guard.forced
    assert signal.getsignal(signal.SIGTERM) is before


def test_interrupt_guard_leaves_an_ignored_sigint_ignored():
    """A background job (`cmd &`, nohup) starts with SIGINT ignored: the guard keeps it so."""
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupt_guard() as guard:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # SIGTERM still deferred
            os.kill(os.getpid(), signal.SIGINT)
            guard.check()  # ignored: no request
            assert not guard.requested
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
