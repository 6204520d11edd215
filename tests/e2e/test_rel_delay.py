"""The loop delay measured before OFFBOARD, against what the gains tolerate.

The shipped flight gains are stable up to about 170 ms of loop delay
(``loop_delay_max_s``, docs/flight_gains.md); a slow radio has 40-300 ms. ``ibsmc-fly``
measures the delay (TIMESYNC answers, in vehicle time) and refuses to
switch to OFFBOARD with gains that cannot fly it. Mock instance 38 with its offboard link
delayed 150 ms each way (vehicle time), at 6x.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from _mockproc import ROOT
from _reactions import observe
from _relrig import fly_hover, rel_mock
from flight_rig import finish, summary

from ibsmc_offboard.errors import ConfigError
from ibsmc_offboard.params import CONFIG_DIR, load_gains

SPEED = 6.0
ONE_WAY_S = 0.15


def _measured_ms(err: str) -> float:
    m = re.search(r"loop delay: (\d+) ms of vehicle time \(TIMESYNC", err)
    assert m is not None, err[-2000:]
    return float(m.group(1))


def test_the_gains_state_the_delay_they_tolerate(tmp_path: Path) -> None:
    assert load_gains(CONFIG_DIR / "gains_flight.yaml").loop_delay_max_s == 0.17
    assert load_gains(CONFIG_DIR / "gains_radio.yaml").loop_delay_max_s == 0.55
    assert load_gains(CONFIG_DIR / "gains_paper.yaml").loop_delay_max_s is None
    text = (CONFIG_DIR / "gains_flight.yaml").read_text()
    bad = tmp_path / "g.yaml"
    bad.write_text(text.replace("loop_delay_max_s: 0.17", "loop_delay_max_s: -0.1"))
    line = 1 + text.splitlines().index(next(x for x in text.splitlines()
                                           if x.startswith("loop_delay_max_s")))
    with pytest.raises(ConfigError) as exc:
        load_gains(bad)
    msg = str(exc.value)
    assert f"g.yaml:{line}" in msg and "loop_delay_max_s" in msg and "\n" not in msg


@pytest.mark.e2e
def test_gains_that_cannot_fly_the_measured_delay_are_refused_before_offboard(
        tmp_path: Path) -> None:
    with rel_mock(tmp_path, 38, SPEED, "--link-offboard",
                  f"latency={ONE_WAY_S * 1e3:.0f}ms") as mock:
        rc, out, err = finish(fly_hover(tmp_path, mock.client_port, hold_s=3.0), 90)
        st = mock.ctl.status()
        assert rc == 5, err[-2000:]
        assert "exceeds the 170 ms the gains 'flight-px4-cascade' tolerate" in err
        assert "gains_radio.yaml" in err.strip().splitlines()[-1]
        assert "Traceback" not in err
        # the link's 2 x 150 ms, and what the host adds (x 6 at 6x: a loaded machine's
        # milliseconds of wall time are tens of milliseconds of vehicle time)
        assert 2 * ONE_WAY_S * 1e3 <= _measured_ms(err) <= 2 * ONE_WAY_S * 1e3 + 150
        # nothing was armed or engaged
        assert not st["armed"] and "OFFBOARD" not in [e["mode"] for e in st["nav_events"]]
        observe("delay", f"measured {_measured_ms(err):.0f} ms for 2 x "
                         f"{ONE_WAY_S * 1e3:.0f} ms: refused before OFFBOARD (exit {rc}), "
                         "nothing armed; the radio gains fly it")
        # the radio gains (designed for 300 ms) take the same link
        gains = str(ROOT / "configs" / "gains_radio.yaml")
        rc, out, err = finish(fly_hover(tmp_path, mock.client_port, "--gains", gains,
                                        hold_s=3.0, name="radio"), 120)
    assert rc == 0, err[-2000:]
    assert "the gains tolerate 550 ms" in err and "warning: loop delay" in err
    assert "warning: the control runs at" not in err     # a slow link, not a thin one
    assert summary(tmp_path, "radio")["link"]["loop_delay_ms"] >= 2 * ONE_WAY_S * 1e3
