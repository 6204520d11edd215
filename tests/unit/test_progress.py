"""The long commands' progress display (ibsmc_offboard/progress.py): a line rewritten in
place on a terminal, a few whole lines elsewhere."""

from __future__ import annotations

import io

from ibsmc_offboard.progress import Progress


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def fake_clock(step_s: float):  # type: ignore[no-untyped-def]
    t = [0.0]

    def clock() -> float:
        t[0] += step_s
        return t[0]
    return clock


def test_not_a_tty_prints_a_line_per_tenth_not_per_step() -> None:
    out = io.StringIO()
    p = Progress(200, "campaign", out, clock=fake_clock(0.5))
    for i in range(200):
        p.step(f"flight {i}")
    p.close()
    lines = out.getvalue().splitlines()
    assert 10 <= len(lines) <= 12, lines
    assert "\r" not in out.getvalue()
    assert lines[-1].startswith("campaign: 200/200 (100 %)")
    assert "left" in lines[0] and "flight 19" in lines[0]


def test_not_a_tty_also_prints_after_every_s_of_silence() -> None:
    out = io.StringIO()
    p = Progress(1000, "fleet", out, clock=fake_clock(40.0), every_s=30.0)
    for _ in range(5):
        p.step()
    assert len(out.getvalue().splitlines()) == 5


def test_a_tty_rewrites_one_line() -> None:
    out = Tty()
    p = Progress(3, "readings", out, clock=fake_clock(1.0))
    for name in ("literal", "body-rates", "x"):
        p.step(name)
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
    assert "readings: 3/3 (100 %)" in text
