"""The one progress rule of the commands (hisrig.cli._progress) and the bars built on it."""

from __future__ import annotations

import io
import sys

import pytest
from _cli_doubles import FakeStream

from hisrig.cli._progress import Progress, is_terminal, shows_bar

pytest.importorskip("tqdm")


class BrokenStream(io.StringIO):
    def isatty(self) -> bool:
        raise ValueError("I/O operation on closed file")


def test_a_bar_shows_only_on_a_terminal_when_wanted_and_worth_it(monkeypatch: pytest.MonkeyPatch) -> None:
    assert shows_bar(FakeStream(True))
    assert not shows_bar(FakeStream(False))
    assert not shows_bar(FakeStream(True), enabled=False)  # --no-progress
    assert not shows_bar(FakeStream(True), long_enough=False)
    assert not is_terminal(object()) and not is_terminal(BrokenStream())
    monkeypatch.setitem(sys.modules, "tqdm", None)  # tqdm not installed
    assert not shows_bar(FakeStream(True))
    p = Progress(10, desc="x", unit="s", stream=FakeStream(True))
    assert not p.bar


def test_on_a_terminal_the_bar_rewrites_its_line() -> None:
    tty = FakeStream(True)
    p = Progress(10, desc="work", unit="s", stream=tty)
    assert p.bar
    for n in range(11):
        p.set(n)
    p.close()
    assert "\r" in tty.getvalue() and "work" in tty.getvalue()


def test_not_on_a_terminal_nothing_per_update_or_plain_lines() -> None:
    log = FakeStream(False)
    p = Progress(10, desc="work", unit="s", stream=log)
    for n in range(11):
        p.set(n, postfix="a")
    p.status("a status line")
    p.write("  a: done")
    p.close()
    assert log.getvalue() == "  a: done\n"
    log = FakeStream(False)
    p = Progress(10, desc="work", unit="s", stream=log, plain_every_s=0.0)
    p.set(4, postfix="a")
    p.advance(6)
    assert log.getvalue() == "work: 4/10 s (a)\nwork: 10/10 s\n"
    log = FakeStream(False)
    Progress(10, desc="work", unit="s", stream=log, plain_every_s=0.0, enabled=False).set(3)
    assert log.getvalue() == ""


@pytest.mark.parametrize("tty", [False, True])
def test_the_optimiser_bar_writes_no_carriage_return_off_a_terminal(monkeypatch: pytest.MonkeyPatch, tty: bool) -> None:
    from hisrig.cli.optimise import _Bar

    stream = FakeStream(tty)
    monkeypatch.setattr(sys, "stderr", stream)
    bar = _Bar(40, enabled=True)
    for name in ("his-15bar", "his-20bar"):
        for e in range(0, 21, 5):
            bar.update(name, e, 20)
    bar.close()
    if tty:
        assert "\r" in stream.getvalue() and "optimise" in stream.getvalue()
    else:
        assert stream.getvalue() == ""


def test_the_campaign_bar_off_a_terminal_prints_status_lines_and_no_carriage_return(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from hisrig.cli.campaign import CampaignProgress

    stream = FakeStream(False)
    monkeypatch.setattr(sys, "stderr", stream)
    bar = CampaignProgress(20.0, enabled=True, desc="campaign default")
    for i in range(11):
        bar("sine-2hz", float(i), 10.0)
    bar.note("sine-2hz", "ok")
    bar.close()
    assert "\r" not in stream.getvalue()
    assert stream.getvalue().endswith("  sine-2hz: ok\n")
