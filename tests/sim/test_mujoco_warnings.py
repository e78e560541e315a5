"""MuJoCo warnings go to Python logging, never to a MUJOCO_LOG.TXT in the working directory."""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import mujoco
import pytest

import tensegrity_sim.physics  # noqa: F401  (installs the handler on import, as every user does)


def test_an_unstable_step_logs_and_writes_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    monkeypatch.chdir(tmp_path)
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='0.1'/></body></worldbody></mujoco>"
    )
    data = mujoco.MjData(model)
    data.qvel[:] = math.nan  # MuJoCo warns (bad qvel/qacc) and resets
    with caplog.at_level(logging.WARNING, logger="mujoco"):
        mujoco.mj_step(model, data)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQVEL].number > 0
    assert any("MuJoCo" in r.getMessage() for r in caplog.records)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists(), os.listdir(tmp_path)
