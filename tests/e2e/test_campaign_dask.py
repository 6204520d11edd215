"""The campaign through Dask's local cluster: each flight a task that starts its own mock
and ``ibsmc-fly`` on free ports (real processes, real MAVLink, lockstep); the hover
mission, one draw, both controllers: two flights on two worker processes."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed")

from bench import campaign as cp  # noqa: E402

HOVER = Path(__file__).resolve().parents[2] / "missions" / "hover.yaml"


@pytest.mark.e2e
def test_flights_run_as_dask_tasks_on_the_local_cluster(tmp_path: Path) -> None:
    s = cp.run_campaign(out=tmp_path, draws=1, seed=11, n_jobs=2, mission=HOVER, dask=True)
    assert s["engine"] == "dask" and s["flights"] == 2
    with open(tmp_path / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["controller"] for r in rows) == ["ibsmc", "px4"]
    draw = cp.make_draws(11, 1)[0]
    for r in rows:
        assert int(r["seed"]) == draw.seed and float(r["mass_scale"]) == draw.mass_scale
        assert r["exit_code"] == "0" and r["landed"] == "True", r["reason"]
        assert math.isfinite(float(r["rms_3d_m"])) and int(r["samples"]) > 0
        assert r["lockstep_held"] == "True", r       # in lockstep, and never left it
        assert float(r["offboard_t_s"]) > 0.0                # when it left the ground
    assert (tmp_path / "cdf.png").stat().st_size > 0 and (tmp_path / "table.md").exists()
    # the same bytes as the same draw flown on this process's threads
    cp.run_campaign(out=tmp_path / "threads", draws=1, seed=11, n_jobs=2, mission=HOVER)
    assert (tmp_path / "results.csv").read_bytes() == \
        (tmp_path / "threads" / "results.csv").read_bytes()
