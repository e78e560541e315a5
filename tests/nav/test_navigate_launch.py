"""`ros2 launch tensegrity_bringup navigate.launch.py` under the real ROS 2 command line.

The CLI (``ros2``, ``launch``, ``launch_ros``) is installed from the upstream sources in the shared
``ros2cli`` folder beside the clone (its ``install.sh``; ``$TQD_ROS2CLI_DIR`` to point elsewhere)
into this venv; where the folder is absent the tests are skipped with the reason, under CI that is
a failure. Checked: a bad argument stops the launch with the reason before any node starts; the
navigator of the launched graph takes a goal from ``ros2 action send_goal --feedback /navigate``
and reaches it; Ctrl-C ends the launch with the motors at 0.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from harness import reserve_domain_id, ros_environment, wait_until

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]


def ros2_environment(domain: int) -> dict[str, str]:
    """The test environment with the real ``ros2`` CLI installed and its overlay sourced."""
    given = os.environ.get("TQD_ROS2CLI_DIR", "")
    source = Path(given) if given else REPO.parent / "shared" / "ros2cli"
    if not (source / "install.sh").is_file():
        reason = f"no ros2cli sources at {source} (set TQD_ROS2CLI_DIR; see its README)"
        if os.environ.get("CI", "").lower() not in ("", "0", "false", "no"):
            pytest.fail(f"CI must run the ros2 launch tests: {reason}")
        pytest.skip(reason)
    venv = Path(sys.prefix)
    dest = Path(os.environ.get("TQD_ROS2CLI_DEST", "") or venv / "ros2cli")
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "COLCON_IGNORE").touch()
    with (dest / ".install.lock").open("w") as lock:  # worktrees and tests sharing one venv
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = subprocess.run(["bash", str(source / "install.sh"), str(venv), str(dest)],
                              capture_output=True, text=True, timeout=900, check=False)  # fmt: skip
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    # local_setup: only the overlay itself (setup.bash would also source the workspaces that
    # were sourced when it was built: another clone's install/ could shadow this one's)
    local = dest / "ros2cli_ws" / "install" / "local_setup.bash"
    out = subprocess.run(["bash", "-c", f'source "{local}" && env -0'], capture_output=True,
                         check=True, timeout=60, env=ros_environment(domain))  # fmt: skip
    return dict(i.split("=", 1) for i in out.stdout.decode().split("\0") if "=" in i)


class Launch:
    """``ros2 launch`` in its own session, output captured."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.process = subprocess.Popen(
            ["ros2", "launch", "tensegrity_bringup", "navigate.launch.py", *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, start_new_session=True,
        )  # fmt: skip
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for raw in iter(self.process.stdout.readline, b""):
            self.output.append(raw.decode(errors="replace"))

    def text(self) -> str:
        return "".join(self.output)

    def stop(self, timeout: float = 60.0) -> int:
        """Ctrl-C (SIGINT to the launch's process group), SIGKILL after ``timeout``."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGINT)
        try:
            code = self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.process.pid, signal.SIGKILL)
            code = self.process.wait(10)
        self._reader.join(5)
        return code


def test_a_bad_argument_stops_the_launch_before_any_node(tmp_path: Path) -> None:
    with reserve_domain_id() as domain:
        env = ros2_environment(domain)
        for args, reason in [
            (["goals:=1.5,0"], "goal 1 (1.5, 0): target (1.500, 0.000) m is outside the arena"),
            (["repertoire:=/nonexistent/exp"], "does not exist"),
            (["damage:=speed=2"], "KEY one of motor_gains, floor_friction"),
            (["lab:=moon"], "lab:=moon: expected sim or real"),
        ]:
            run = subprocess.run(
                ["ros2", "launch", "tensegrity_bringup", "navigate.launch.py",
                 f"results:={tmp_path / 'r'}", *args],
                capture_output=True, text=True, env=env, timeout=120, check=False,
            )  # fmt: skip
            out = run.stdout + run.stderr
            assert run.returncode != 0, out
            assert reason in out, out
            assert "process started" not in out  # no node was started
        assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_ros2_action_send_goal_reaches_a_goal_on_the_launched_graph(tmp_path: Path) -> None:
    from tensegrity_nav.report import read_episodes

    with reserve_domain_id() as domain:
        env = ros2_environment(domain)
        launch = Launch(["goals:=none", "live_view:=false", f"results:={tmp_path}", "run_id:=l"], env)
        try:
            assert wait_until(lambda: "navigator ready" in launch.text()
                              or launch.process.poll() is not None, 180), launch.text()[-3000:]  # fmt: skip
            assert launch.process.poll() is None, launch.text()[-3000:]
            started = time.monotonic()
            goal = subprocess.run(
                ["ros2", "action", "send_goal", "--feedback", "/navigate",
                 "tensegrity_msgs/action/Navigate", "{x: 0.3, y: 0.1, tolerance: 0.1}"],
                capture_output=True, text=True, env=env, timeout=420, check=False,
            )  # fmt: skip
            print(f"send_goal answered after {time.monotonic() - started:.0f} s")
        finally:
            code = launch.stop()
    out = goal.stdout
    assert goal.returncode == 0, out + goal.stderr
    assert "Goal accepted" in out and "Feedback:" in out, out
    assert "Goal finished with status: SUCCEEDED" in out, out
    assert "distance_left:" in out and "status: 0" in out  # Navigate.Result.STATUS_REACHED
    text = launch.text()
    assert code == 0, text[-3000:]
    assert "all struts commanded to 0 and acknowledged" in text
    assert "Traceback" not in text
    episodes, problems = read_episodes([tmp_path / "l"])
    assert not problems and len(episodes) == 1 and episodes[0].reached
