"""The real `ros2` on the installed workspace, no graph: packages, interfaces, help, bad arguments.

`ros2 pkg executables` lists every console script of each package's setup.py; `ros2 interface
show` prints every interface of tensegrity_msgs; `ros2 run PKG EXE --help` of every command-line
executable; `ros2 launch ... --show-args` of every launch file. A bad launch argument of
sim_lab.launch.py (`n_arm:=-1`, an unknown protocol or emitter, a missing params file) gives its
clear error and a non-zero exit before any node starts (nothing moved); a node that fails at
start (the planner's configuration error, from a params file) stops every other node of the
launch, in order, and the launch exits non-zero.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from harness import free_port
from ros2tools.cli import REPO, Ros2, group_alive

PACKAGES = {  # package -> its folder (setup.py)
    "tensegrity_sim": "src/tensegrity_sim", "tensegrity_driver": "tensegrity_driver",
    "mocap_bridge": "mocap_bridge", "tensegrity_qd": "tensegrity_qd",
    "tensegrity_live": "src/tensegrity_live", "tensegrity_nav": "src/tensegrity_nav",
    "tensegrity_bringup": "src/tensegrity_bringup",
}  # fmt: skip
HELP = [  # command-line executables (argparse): `ros2 run PKG EXE --help`
    ("tensegrity_qd", "report"), ("tensegrity_qd", "summary"), ("tensegrity_qd", "rebuild"),
    ("tensegrity_qd", "replay"), ("tensegrity_qd", "repeatability_report"),
    ("tensegrity_qd", "study"), ("tensegrity_live", "live_layout"),
    ("tensegrity_nav", "nav_report"), ("tensegrity_bringup", "demo"),
    ("tensegrity_bringup", "graph"),
]  # fmt: skip
DOMAIN = 0  # no graph: nothing here talks over DDS except the failing-node launch (own domain)


def console_scripts(folder: str) -> set[str]:
    """Entry-point names of a package's setup.py (read as text: `name = module:func` lines)."""
    text = (REPO / folder / "setup.py").read_text()
    block = text.split('"console_scripts"', 1)[1].split("]", 1)[0]
    return set(re.findall(r'"([A-Za-z_][A-Za-z0-9_]*) = ', block))


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_pkg_executables_lists_every_console_script(ros2: Ros2, package: str) -> None:
    out = ros2.ok(DOMAIN, "pkg", "executables", package)
    listed = {line.split()[1] for line in out.splitlines() if line.startswith(package + " ")}
    assert listed == console_scripts(PACKAGES[package]), out


def interfaces() -> list[str]:
    root = REPO / "tensegrity_msgs"
    return sorted(f"tensegrity_msgs/{p.parent.name}/{p.stem}"
                  for kind in ("msg", "srv", "action") for p in (root / kind).glob(f"*.{kind}"))  # fmt: skip


def test_interface_show_every_tensegrity_msgs_interface(ros2: Ros2) -> None:
    listed = set(ros2.ok(DOMAIN, "interface", "package", "tensegrity_msgs").split())
    assert listed == set(interfaces())
    for name in interfaces():
        shown = ros2.ok(DOMAIN, "interface", "show", name)
        source = (REPO / "tensegrity_msgs" / name.split("/")[1] / f"{name.split('/')[2]}.{name.split('/')[1]}").read_text()
        fields = [line.split()[1] for line in source.splitlines()
                  if line.strip() and not line.lstrip().startswith(("#", "---")) and "=" not in line.split("#")[0]]  # fmt: skip
        for field_name in fields:
            assert re.search(rf"\b{field_name}\b", shown), (name, field_name, shown)


@pytest.mark.parametrize(("package", "exe"), HELP)
def test_ros2_run_help(ros2: Ros2, package: str, exe: str) -> None:
    out = ros2.ok(DOMAIN, "run", package, exe, "--help", timeout=120)
    assert out.startswith("usage:") and exe in out.splitlines()[0], out[:500]


@pytest.mark.parametrize("launch", ["sim_lab.launch.py", "lab.launch.py"])
def test_launch_show_args(ros2: Ros2, launch: str) -> None:
    out = ros2.ok(DOMAIN, "launch", "tensegrity_bringup", launch, "--show-args")
    for arg in ("n_shared", "n_arm", "protocol", "emitter", "seed", "results", "live_view"):
        assert f"'{arg}':" in out, out


BAD = {
    "n_arm:=-1": "n_arm:='-1': budget must be a positive integer, got -1",
    "protocol:=nope": "map_elites: unknown protocol 'nope'",
    "emitter:=nope": "map_elites: unknown emitter 'nope'",
    "params_file:=/nonexistent/params.yaml": "params_file:='/nonexistent/params.yaml': no such file",
    "rtf:=-2": "rtf:='-2': rtf must be >= 0",
}


@pytest.mark.parametrize("argument", sorted(BAD))
def test_bad_launch_argument_stops_before_anything_starts(ros2: Ros2, argument: str, tmp_path: Path) -> None:
    done = ros2.run(DOMAIN, "launch", "tensegrity_bringup", "sim_lab.launch.py", argument,
                    f"results:={tmp_path}", f"qtm_port:={free_port()}", "live_view:=false")  # fmt: skip
    out = done.stdout + done.stderr
    assert done.returncode != 0, out
    assert BAD[argument] in out, out
    assert "process started" not in out, "a node started despite the bad argument"
    assert not any(tmp_path.iterdir()), "an experiment folder was made"


@pytest.mark.integration
@pytest.mark.slow
def test_node_failing_at_start_stops_the_launch(ros2: Ros2, domain_id: int, tmp_path: Path) -> None:
    # a value only the planner checks (the launch's arguments are fine): its configuration error
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"map_elites": {"ros__parameters": {"threshold": -5}}}))
    launch = ros2.start(domain_id, tmp_path / "launch.log", "launch", "tensegrity_bringup",
                        "sim_lab.launch.py", f"params_file:={bad}", f"results:={tmp_path / 'r'}",
                        f"qtm_port:={free_port()}", "live_view:=false")  # fmt: skip
    try:
        code = launch.wait(300)
    finally:
        launch.close()
        ros2.stop_daemon(domain_id)
    log = launch.log()
    assert code != 0, log[-4000:]
    assert "map_elites: configuration error: threshold" in log, log[-4000:]
    assert "map_elites exited with code 2" in log, log[-4000:]
    for name in ("sim_lab", "motor_driver", "qtm_bridge", "behavior_descriptor",
                 "trial_recorder", "viz_publisher"):  # fmt: skip
        assert re.search(rf"\[{name}-\d+\]: process (has finished cleanly|has died)", log), name
    assert "drive [" not in log, "a drive ran"
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").rglob("*.mcap"))
    assert not group_alive(launch.process.pid)
