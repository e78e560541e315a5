"""A strut that stops during a drive fails the trial (real processes): never an OK trial.

The simulated lab's fault injection makes strut 2 ignore every write mid-drive (its keep-alives
no longer arrive), so its firmware watchdog stops its motor: the driver's drive result is a driver
fault naming the strut, the planner records the trial as such ("driver: ...") and retries it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from driver.ros_client import DriverClient
from harness import Graph, start_lab, wait_until
from integration.test_paper_experiment import start_planner, write_params
from sim.sim_clients import LabProbe

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

DRIVER_FAULT = 3


def records(exp: Path) -> list[dict[str, Any]]:
    path = exp / "trials.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_a_watchdog_stop_mid_drive_is_a_driver_fault_naming_the_strut(
    graph: Graph, tmp_path: Path
) -> None:
    results = tmp_path / "results"
    # Real time, 4 s drives and a 3 s cooldown: the fault lands mid-drive, and is cleared (and
    # the strut re-armed) before the retry starts.
    params, bus = write_params(tmp_path, results, "wd", duration=4.0, cooldown=3.0,
                               n_shared=3, n_arm=1)  # fmt: skip
    overrides = yaml.safe_load(params.read_text())
    overrides["sim_lab"]["ros__parameters"]["real_time_factor"] = 1.0
    params.write_text(yaml.safe_dump(overrides))
    start_lab(graph, params, bus)
    planner = start_planner(graph, params)
    lab = next(n for n in graph.nodes if n.name.endswith("sim_lab"))
    exp = results / "wd"
    probe = LabProbe(graph.domain_id, probe_name="wd_probe")
    client = DriverClient(probe.context, name="wd_client")
    try:
        assert wait_until(lambda: "[1/" in planner.log(), 200.0), planner.log()[-3000:]
        assert client.wait_for(lambda: bool(client.states) and client.states[-1].driving, 60.0)
        time.sleep(1.0)  # trial 1 is 1 s into its 4 s drive
        probe.set_faults(ignore_writes_struts=["TQD-Strut-2"])
        assert wait_until(lambda: "TQD-Strut-2: motor stopped (watchdog" in lab.log(), 10.0), (
            lab.log()[-3000:]
        )
        assert wait_until(lambda: len(records(exp)) >= 2, 60.0), planner.log()[-3000:]
        probe.set_faults(ignore_writes_struts=[])
        client.stop()  # the 0 re-arms the strut its watchdog stopped (the contract's re-arm)
        faulted = records(exp)[1]
        print(f"trial 1: status {faulted['status']} detail {faulted['status_detail']!r}")
        assert faulted["trial_id"] == 1
        assert faulted["status"] == DRIVER_FAULT, faulted
        detail = faulted["status_detail"]
        assert detail.startswith("driver: "), detail
        assert "strut_2: the strut reports its motor stopped" in detail, detail
        # The existing retry policy: the same slot again under the next trial id, and that one
        # (strut re-armed, fault cleared) is an ordinary trial.
        assert wait_until(lambda: len(records(exp)) >= 3, 90.0), planner.log()[-3000:]
        retry = records(exp)[2]
        print(f"trial 2: status {retry['status']} slot {retry['slot']} (trial 1 slot "
              f"{faulted['slot']})")  # fmt: skip
        assert retry["slot"] == faulted["slot"], (faulted, retry)
        assert retry["status"] == 0, retry
    finally:
        client.close()
        probe.close()
