"""The launcher's environment (:func:`ibsmc_offboard.simproc.child_env`)."""

from __future__ import annotations

import os

import pytest

from ibsmc_offboard.simproc import child_env


def test_child_env_is_ours_unbuffered_with_one_blas_thread(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("PYTHONUNBUFFERED", "0")
    monkeypatch.setenv("IBSMC_TEST_PASSED_ON", "yes")
    env = child_env()
    assert env["PYTHONUNBUFFERED"] == "1"
    assert env["OPENBLAS_NUM_THREADS"] == "1"
    assert env["IBSMC_TEST_PASSED_ON"] == "yes"
    assert "OPENBLAS_NUM_THREADS" not in os.environ      # ours is left as it was


def test_child_env_keeps_a_blas_thread_count_the_user_set(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    assert child_env()["OPENBLAS_NUM_THREADS"] == "4"
