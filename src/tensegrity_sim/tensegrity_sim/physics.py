"""ROS-free MuJoCo physics of the simulated vibrating 6-strut tensegrity robot.

One :class:`TensegrityPhysics` owns one ``MjModel``/``MjData`` pair, reused across trials: every
:meth:`TensegrityPhysics.reset` restores the settled rest state (saved once with
``mjSTATE_INTEGRATION``, so repeats are bit-identical) and applies seeded noise.
:func:`evaluate` runs one trial and returns the behaviour ``(dx, dy, dpsi)`` in the robot frame at
trial start, as the project's behaviour descriptor defines it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from tensegrity_sim.model import ModelSpec, build_mjcf
from tensegrity_sim.mujoco_warnings import route_warnings

route_warnings()  # never a MUJOCO_LOG.TXT in the working directory

__all__ = [
    "BodyPose",
    "Damage",
    "NoiseModel",
    "PhysicsConfig",
    "PhysicsFault",
    "TensegrityPhysics",
    "TrialOutcome",
    "check_warnings",
    "evaluate",
    "speed_to_hz",
]


class PhysicsFault(RuntimeError):
    """The simulation became unstable (MuJoCo warning, NaN or explosion); its state is garbage."""


@dataclass(frozen=True)
class NoiseModel:
    """Seeded trial-to-trial variability, applied by :meth:`TensegrityPhysics.reset`.

    ``pose_jitter_m``: std of the start position (x, y); ``yaw_jitter_rad``: std of the start
    heading (both rigid motions of the settled robot, so a still robot stays still); ``motor_phase``: random initial
    rotor angles; ``friction_spread``: relative std of each strut's friction coefficient;
    ``tracking_noise_*``: std of the noise added to :meth:`TensegrityPhysics.tracked_bodies`
    (measurement only, never the ground truth); ``motor_speed_spread``: relative std of each
    motor's speed for the trial (real motors differ by a few percent).
    """

    pose_jitter_m: float = 0.005
    yaw_jitter_rad: float = 0.05
    motor_phase: bool = True
    friction_spread: float = 0.03
    tracking_noise_m: float = 0.0
    tracking_noise_rad: float = 0.0
    motor_speed_spread: float = 0.01

    def __post_init__(self) -> None:
        for name in (
            "pose_jitter_m",
            "yaw_jitter_rad",
            "friction_spread",
            "tracking_noise_m",
            "tracking_noise_rad",
            "motor_speed_spread",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                msg = f"NoiseModel.{name} must be finite and >= 0, got {value!r}"
                raise ValueError(msg)

    @classmethod
    def none(cls) -> NoiseModel:
        """Return the deterministic model: no noise at all."""
        return cls(
            pose_jitter_m=0.0,
            yaw_jitter_rad=0.0,
            motor_phase=False,
            friction_spread=0.0,
            tracking_noise_m=0.0,
            tracking_noise_rad=0.0,
            motor_speed_spread=0.0,
        )

    @property
    def is_none(self) -> bool:
        """Whether this model adds no noise at all."""
        return self == NoiseModel.none()


@dataclass(frozen=True)
class Damage:
    """Damage of the robot and the state of its floor: the robot's, so it survives every reset.

    ``motor_gains[k]``: the fraction of its commanded rotor speed that motor ``k`` still reaches
    (1 = intact, 0 = dead). A vibration motor shakes its strut with the centrifugal force
    ``m e w**2`` of its eccentric mass (m = 3 g, e = 3 mm here), so a motor at gain ``g`` (worn
    brushes, a sagging cell, a loose mount) vibrates at ``g`` times the frequency with ``g**2``
    times the force; below the dead zone's stall frequency (``PhysicsConfig.min_hz``) it stalls.
    A dead motor (0) never turns, although its strut still accepts commands over BLE.

    ``floor_friction``: factor on the sliding friction coefficient of every strut-floor contact
    (0.7 at 1.0; e.g. 0.5 polished or dusty floor, 1.5 rubber mat). MuJoCo takes the larger of the
    two geoms' coefficients for a contact and the floor's own (0.01) is below the struts', so the
    change is applied to the struts' contact coefficient; torsional and rolling friction stay.
    """

    motor_gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    floor_friction: float = 1.0

    def __post_init__(self) -> None:
        gains = tuple(self.motor_gains)
        if len(gains) != 3:
            msg = f"Damage.motor_gains needs 3 values (one per motor), got {list(gains)!r}"
            raise ValueError(msg)
        for k, g in enumerate(gains):
            if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 <= g <= 1:
                msg = f"Damage.motor_gains[{k}] must be a fraction in 0..1, got {g!r}"
                raise ValueError(msg)
        object.__setattr__(self, "motor_gains", tuple(float(g) for g in gains))
        f = self.floor_friction
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0.05 <= f <= 5.0:
            msg = f"Damage.floor_friction must be a factor in 0.05..5, got {f!r}"
            raise ValueError(msg)
        object.__setattr__(self, "floor_friction", float(f))

    @property
    def intact(self) -> bool:
        """Whether nothing is damaged or changed."""
        return self == Damage()

    def describe(self) -> str:
        """Short human-readable summary, e.g. ``motor 2 at 0.00 (dead), floor friction x0.60``."""
        parts = [
            f"motor {k + 1} at {g:.2f}" + (" (dead)" if g == 0 else "")
            for k, g in enumerate(self.motor_gains)
            if g != 1.0
        ]
        if self.floor_friction != 1.0:
            parts.append(f"floor friction x{self.floor_friction:.2f}")
        return ", ".join(parts) or "intact"


@dataclass(frozen=True)
class PhysicsConfig:
    """Simulation settings; ``model`` holds the robot's physical parameters."""

    model: ModelSpec = field(default_factory=ModelSpec)
    jacobian: str = "sparse"  # "dense", "sparse" or "auto"
    dead_zone: int = 40  # commands below this give 0 Hz (motor stalls)
    min_hz: float = 20.0  # rotor frequency at the dead-zone edge
    max_hz: float = (
        80.0  # rotor frequency at command 255 (above ~100 Hz the robot hops chaotically)
    )
    settle_time: float = 2.0  # s of motors-off settling before the rest state is saved
    # s between yaw samples (unwrapping) and fault checks, at most: every step() call ends with one
    sample_period: float = 0.01
    max_speed: float = 30.0  # m/s; any strut faster than this is an explosion
    max_height: float = 2.0  # m; any strut higher than this (or below -0.1 m) is an explosion
    body_names: tuple[str, str, str] = ("strut_1", "strut_2", "strut_3")
    # What a real robot has and the first simulated one (robot "v1") lacked; the defaults leave
    # v1 bit-identical. ``speed_curve``: exponent of the command-to-frequency curve above the
    # dead zone (1 = linear; > 1: a PWM-driven coin motor gains speed slowly at first);
    # ``motor_gains``: each motor's own frequency factor (real motors and their mounts differ);
    # ``supply_sag``: fraction of its frequency a running motor loses per other running motor
    # (one small battery feeds all three, its voltage sags under load).
    speed_curve: float = 1.0
    motor_gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    supply_sag: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.model.timestep <= 0.01:
            msg = f"timestep must be in (0, 0.01] s, got {self.model.timestep!r}"
            raise ValueError(msg)
        if not 0 <= self.dead_zone <= 255:
            msg = f"dead_zone must be in 0..255, got {self.dead_zone!r}"
            raise ValueError(msg)
        if not 0 <= self.min_hz <= self.max_hz:
            msg = f"need 0 <= min_hz <= max_hz, got {self.min_hz!r}, {self.max_hz!r}"
            raise ValueError(msg)
        if self.jacobian not in ("dense", "sparse", "auto"):
            msg = f"jacobian must be 'dense', 'sparse' or 'auto', got {self.jacobian!r}"
            raise ValueError(msg)
        if len(self.body_names) != 3:
            msg = f"body_names must name 3 bodies, got {self.body_names!r}"
            raise ValueError(msg)
        if not (math.isfinite(self.speed_curve) and 0.2 <= self.speed_curve <= 5.0):
            msg = f"speed_curve must be an exponent in 0.2..5, got {self.speed_curve!r}"
            raise ValueError(msg)
        if len(self.motor_gains) != 3 or not all(0.2 <= g <= 1.5 for g in self.motor_gains):
            msg = f"motor_gains must be 3 factors in 0.2..1.5, got {self.motor_gains!r}"
            raise ValueError(msg)
        if not 0.0 <= self.supply_sag <= 0.4:
            msg = f"supply_sag must be a fraction in 0..0.4, got {self.supply_sag!r}"
            raise ValueError(msg)

    @property
    def timestep(self) -> float:
        """Integration timestep in seconds."""
        return self.model.timestep


@dataclass(frozen=True)
class BodyPose:
    """Pose of one tracked body: world position (m) and world-from-body rotation (x along strut)."""

    name: str
    position: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3)


@dataclass(frozen=True)
class TrialOutcome:
    """Result of one trial in the robot frame at trial start (m, m, rad in [-pi, pi])."""

    dx: float
    dy: float
    dpsi: float
    ok: bool
    message: str
    duration: float


def speed_to_hz(speed: int, config: PhysicsConfig) -> float:
    """Map a motor command 0..255 to the rotor frequency in Hz (dead zone, then linear)."""
    if speed < config.dead_zone or speed <= 0:
        return 0.0
    if config.dead_zone >= 255:
        return config.max_hz
    frac = (speed - config.dead_zone) / (255 - config.dead_zone)
    if config.speed_curve != 1.0:
        frac = frac**config.speed_curve
    return config.min_hz + (config.max_hz - config.min_hz) * frac


_WARNING_NAMES = [
    name
    for name, value in sorted(mujoco.mjtWarning.__members__.items(), key=lambda kv: int(kv[1]))
    if name != "mjNWARNING"
]


def check_warnings(data: mujoco.MjData) -> None:
    """Raise :class:`PhysicsFault` if any MuJoCo warning counter is non-zero.

    MuJoCo reacts to a bad acceleration by silently resetting ``MjData``; the warning counters are
    the only trace left, so any of them marks the trial as garbage.
    """
    if not data.warning.number.any():
        return
    bad = [
        f"{name} x{data.warning[i].number} (info {data.warning[i].lastinfo})"
        for i, name in enumerate(_WARNING_NAMES)
        if data.warning[i].number > 0
    ]
    if bad:
        msg = f"MuJoCo warnings at t={data.time:.4f} s: " + ", ".join(bad)
        raise PhysicsFault(msg)


def _yaw(rot: np.ndarray) -> float:
    """ZYX yaw of a world-from-body rotation matrix."""
    return math.atan2(float(rot[1, 0]), float(rot[0, 0]))


def _wrap(angle: float) -> float:
    """Wrap an angle to [-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


class TensegrityPhysics:
    """The robot on a flat floor: 3 vibration motors, 3 tracked motor struts."""

    def __init__(
        self,
        config: PhysicsConfig = PhysicsConfig(),
        noise: NoiseModel = NoiseModel(),
        seed: int = 0,
        damage: Damage = Damage(),
    ) -> None:
        self._config = config
        self._noise = noise
        self._damage = damage
        self._seed_rng = np.random.default_rng(seed)
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(config.model))
        self.model.opt.jacobian = {
            "dense": mujoco.mjtJacobian.mjJAC_DENSE,
            "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
            "auto": mujoco.mjtJacobian.mjJAC_AUTO,
        }[config.jacobian]
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._body_ids = []
        for name in config.body_names:
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if bid < 0:
                msg = f"unknown body name {name!r} in PhysicsConfig.body_names"
                raise ValueError(msg)
            self._body_ids.append(bid)
        self._strut_ids = [m.body(f"strut_{k}").id for k in range(1, 7)]
        self._strut_geoms = [m.geom(f"strut_{k}_geom").id for k in range(1, 7)]
        self._base_friction = m.geom_friction[self._strut_geoms, 0].copy()
        self._free_qpos = [int(m.jnt_qposadr[m.joint(f"strut_{k}_free").id]) for k in range(1, 7)]
        self._free_dof = [int(m.jnt_dofadr[m.joint(f"strut_{k}_free").id]) for k in range(1, 7)]
        self._lin_dof = np.array([v + i for v in self._free_dof for i in range(3)])
        self._motor_qpos = [int(m.jnt_qposadr[m.joint(f"strut_{k}_motor").id]) for k in (1, 2, 3)]
        self._steps_per_sample = max(1, round(config.sample_period / m.opt.timestep))
        self._speeds: tuple[int, int, int] = (0, 0, 0)
        self._speed_factor = np.ones(3)
        self._friction_noise = np.ones(6)
        self._track_rng = np.random.default_rng(seed)
        self._nsteps = 0
        self._target_time = 0.0
        self._settled = self._settle()
        self._yaw_unwrapped = 0.0
        self._last_yaw = 0.0
        self.reset(seed)

    # ------------------------------------------------------------------ set-up
    def _settle(self) -> np.ndarray:
        """Let the robot come to rest with motors off and return its integration state."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        n = round(self._config.settle_time / m.opt.timestep)
        mujoco.mj_step(m, d, nstep=n)
        check_warnings(d)
        self._check_explosion()
        size = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION)
        state = np.empty(size)
        mujoco.mj_getState(m, d, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        return state

    @property
    def config(self) -> PhysicsConfig:
        """The configuration this physics was built with."""
        return self._config

    @property
    def noise(self) -> NoiseModel:
        """The noise model applied at the next :meth:`reset`."""
        return self._noise

    @noise.setter
    def noise(self, value: NoiseModel) -> None:
        self._noise = value

    @property
    def damage(self) -> Damage:
        """The robot's damage; setting it takes effect at once and survives :meth:`reset`."""
        return self._damage

    @damage.setter
    def damage(self, value: Damage) -> None:
        if not isinstance(value, Damage):
            msg = f"damage must be a Damage, got {value!r}"
            raise ValueError(msg)
        self._damage = value
        self._apply_friction()
        self._apply_ctrl()

    def _apply_friction(self) -> None:
        self.model.geom_friction[self._strut_geoms, 0] = (
            self._base_friction * self._friction_noise * self._damage.floor_friction
        )

    def reset(self, seed: int | None = None) -> None:
        """Restore the settled state, motors off, time 0, then apply the noise drawn from ``seed``.

        ``seed=None`` draws the next seed from the generator seeded in the constructor.
        """
        if seed is None:
            seed = int(self._seed_rng.integers(0, 2**31 - 1))
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            msg = f"seed must be an int >= 0 or None, got {seed!r}"
            raise ValueError(msg)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, self._settled, mujoco.mjtState.mjSTATE_INTEGRATION)
        d.time = 0.0
        self._speeds = (0, 0, 0)
        self._speed_factor = np.ones(3)
        self._friction_noise = np.ones(6)
        self._nsteps = 0
        self._target_time = 0.0
        d.ctrl[:] = 0.0
        rng = np.random.default_rng([seed, 0x7E5E])
        self._track_rng = np.random.default_rng([seed, 0x7AC4])
        self._apply_noise(rng)
        self._apply_friction()
        mujoco.mj_forward(m, d)
        self._last_yaw = self._ref_yaw()
        self._yaw_unwrapped = self._last_yaw

    def _apply_noise(self, rng: np.random.Generator) -> None:
        noise, d = self._noise, self.data
        # Draw every variate unconditionally so each noise term has a fixed stream position.
        shift = rng.normal(0.0, 1.0, 2) * noise.pose_jitter_m
        dyaw = rng.normal(0.0, 1.0) * noise.yaw_jitter_rad
        phases = rng.uniform(0.0, 2.0 * math.pi, 3)
        fric = 1.0 + rng.normal(0.0, 1.0, 6) * noise.friction_spread
        speed = 1.0 + rng.normal(0.0, 1.0, 3) * noise.motor_speed_spread
        if noise.pose_jitter_m > 0 or noise.yaw_jitter_rad > 0:
            pos = np.array([d.qpos[a : a + 3] for a in self._free_qpos])
            centre = pos.mean(axis=0)
            c, s = math.cos(dyaw), math.sin(dyaw)
            rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            qz = np.array([math.cos(dyaw / 2), 0.0, 0.0, math.sin(dyaw / 2)])
            for k, a in enumerate(self._free_qpos):
                new = rz @ (pos[k] - centre) + centre
                new[:2] += shift
                d.qpos[a : a + 3] = new
                d.qpos[a + 3 : a + 7] = _quat_mul(qz, d.qpos[a + 3 : a + 7])
                v = self._free_dof[k]
                d.qvel[v : v + 3] = rz @ d.qvel[v : v + 3]
        if noise.motor_phase:
            for a, ph in zip(self._motor_qpos, phases, strict=True):
                d.qpos[a] = ph
        if noise.friction_spread > 0:
            self._friction_noise = np.clip(fric, 0.3, 3.0)
        if noise.motor_speed_spread > 0:
            self._speed_factor = np.clip(speed, 0.5, 1.5)

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict[str, Any]:
        """Everything the next steps depend on, as JSON values (:meth:`set_state` is bit-exact).

        MuJoCo's integration state (time, qpos, qvel, act, warm start, ctrl, ...), the poses the
        last step left in ``xpos``/``xmat`` (what :meth:`tracked_bodies` reads before the next
        step), the commands and this trial's noise draws, the step counters, the unwrapped yaw,
        both generators' states and the damage; with the config and noise model it belongs to.
        """
        m, d = self.model, self.data
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        return {
            "config": repr(self._config), "noise": repr(self._noise),
            "mj_integration": state.tolist(), "xpos": d.xpos.ravel().tolist(),
            "xmat": d.xmat.ravel().tolist(), "speeds": list(self._speeds),
            "speed_factor": self._speed_factor.tolist(),
            "friction_noise": self._friction_noise.tolist(), "nsteps": self._nsteps,
            "target_time": self._target_time, "yaw_unwrapped": self._yaw_unwrapped,
            "last_yaw": self._last_yaw, "seed_rng": self._seed_rng.bit_generator.state,
            "track_rng": self._track_rng.bit_generator.state,
            "damage": {"motor_gains": list(self._damage.motor_gains),
                       "floor_friction": self._damage.floor_friction},
        }  # fmt: skip

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue from a :meth:`get_state` of a physics with the same config and noise model.

        ValueError names a state of another robot, noise model or MuJoCo layout.
        """
        for key, mine in (("config", repr(self._config)), ("noise", repr(self._noise))):
            if state.get(key) != mine:
                msg = f"the state is of another {key}: {state.get(key)!r}, this physics has {mine!r}"
                raise ValueError(msg)
        m, d = self.model, self.data
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        values = np.asarray(state["mj_integration"], dtype=np.float64)
        xpos = np.asarray(state["xpos"], dtype=np.float64)
        xmat = np.asarray(state["xmat"], dtype=np.float64)
        if values.size != mujoco.mj_stateSize(m, spec) or xpos.size != d.xpos.size or (
            xmat.size != d.xmat.size
        ):
            msg = "the state does not fit this MuJoCo model (another build of the robot?)"
            raise ValueError(msg)
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, values, spec)
        mujoco.mj_forward(m, d)
        d.xpos[:] = xpos.reshape(d.xpos.shape)  # as the last step left them, not recomputed
        d.xmat[:] = xmat.reshape(d.xmat.shape)
        speeds = [int(v) for v in state["speeds"]]
        self._speeds = (speeds[0], speeds[1], speeds[2])
        self._speed_factor = np.asarray(state["speed_factor"], dtype=np.float64)
        self._friction_noise = np.asarray(state["friction_noise"], dtype=np.float64)
        self._nsteps = int(state["nsteps"])
        self._target_time = float(state["target_time"])
        self._yaw_unwrapped = float(state["yaw_unwrapped"])
        self._last_yaw = float(state["last_yaw"])
        self._seed_rng.bit_generator.state = state["seed_rng"]
        self._track_rng.bit_generator.state = state["track_rng"]
        damage = state["damage"]
        self._damage = Damage(tuple(damage["motor_gains"]), damage["floor_friction"])  # type: ignore[arg-type]
        self._apply_friction()  # ctrl is part of the MuJoCo state

    # ------------------------------------------------------------------ control
    def set_speeds(self, speeds: Sequence[int] | np.ndarray) -> None:
        """Command the 3 motors (ints 0..255); raise ValueError naming the problem otherwise."""
        if isinstance(speeds, np.ndarray):
            speeds = speeds.tolist()
        if isinstance(speeds, (str, bytes)) or not isinstance(speeds, Sequence):
            msg = f"speeds must be a sequence of 3 ints 0..255, got {speeds!r}"
            raise ValueError(msg)
        if len(speeds) != 3:
            msg = f"speeds must have exactly 3 values, got {len(speeds)}: {list(speeds)!r}"
            raise ValueError(msg)
        checked = []
        for i, s in enumerate(speeds):
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)):
                msg = f"speeds[{i}] must be an int 0..255, got {s!r} ({type(s).__name__})"
                raise ValueError(msg)
            if not 0 <= int(s) <= 255:
                msg = f"speeds[{i}] = {int(s)} is out of range 0..255"
                raise ValueError(msg)
            checked.append(int(s))
        self._speeds = (checked[0], checked[1], checked[2])
        self._apply_ctrl()

    def _apply_ctrl(self) -> None:
        """Rotor speed targets from the commands, the motors' spread and their damage."""
        cfg = self._config
        senses = cfg.model.spin_senses
        running = sum(1 for v in self._speeds if speed_to_hz(v, cfg) > 0)
        for k in range(3):
            hz = speed_to_hz(self._speeds[k], cfg) * self._speed_factor[k]
            if cfg.motor_gains[k] != 1.0:
                hz *= cfg.motor_gains[k]
            if cfg.supply_sag > 0.0 and hz > 0.0:
                hz *= 1.0 - cfg.supply_sag * (running - 1)
            gain = self._damage.motor_gains[k]
            if gain < 1.0:
                hz *= gain
                if hz < self._config.min_hz:  # a weakened motor stalls below the dead zone
                    hz = 0.0
            self.data.ctrl[k] = senses[k] * 2.0 * math.pi * hz

    @property
    def speeds(self) -> tuple[int, int, int]:
        """The current motor commands."""
        return self._speeds

    # ------------------------------------------------------------------ stepping
    def step(self, seconds: float) -> None:
        """Advance by whole timesteps; raise PhysicsFault on instability.

        The fractional remainder is carried to the next call, so many small steps (e.g. 1/300 s
        per mocap frame) keep ``time`` within half a timestep of their sum.
        """
        if not math.isfinite(seconds) or seconds < 0:
            msg = f"seconds must be finite and >= 0, got {seconds!r}"
            raise ValueError(msg)
        m, d = self.model, self.data
        self._target_time += seconds
        remaining = math.floor(self._target_time / m.opt.timestep + 0.5) - self._nsteps
        while remaining > 0:
            n = min(remaining, self._steps_per_sample)
            t_before = d.time
            mujoco.mj_step(m, d, nstep=n)
            remaining -= n
            self._nsteps += n
            check_warnings(d)
            if d.time < t_before:
                msg = f"MuJoCo reset the simulation silently (time {t_before:.4f} -> {d.time:.4f})"
                raise PhysicsFault(msg)
            self._check_explosion()
            yaw = self._ref_yaw()
            self._yaw_unwrapped += _wrap(yaw - self._last_yaw)
            self._last_yaw = yaw

    def _check_explosion(self) -> None:
        d, cfg = self.data, self._config
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            msg = f"non-finite state at t={d.time:.4f} s"
            raise PhysicsFault(msg)
        z = d.xpos[self._strut_ids, 2]
        if z.max() > cfg.max_height or z.min() < -0.1:
            msg = f"strut height {z.min():.3f}..{z.max():.3f} m out of bounds at t={d.time:.4f} s"
            raise PhysicsFault(msg)
        lin = d.qvel[self._lin_dof].reshape(-1, 3)
        speed = math.sqrt(float((lin * lin).sum(axis=1).max()))
        if speed > cfg.max_speed:
            msg = f"strut speed {speed:.1f} m/s exceeds {cfg.max_speed} m/s at t={d.time:.4f} s"
            raise PhysicsFault(msg)

    @property
    def time(self) -> float:
        """Simulated seconds since the last reset (whole timesteps)."""
        return self._nsteps * float(self.model.opt.timestep)

    @property
    def timestep(self) -> float:
        """Integration timestep in seconds."""
        return float(self.model.opt.timestep)

    # ------------------------------------------------------------------ observation
    def _ref_yaw(self) -> float:
        return _yaw(self.data.xmat[self._body_ids[0]].reshape(3, 3))

    @property
    def unwrapped_yaw(self) -> float:
        """Reference-strut yaw, unwrapped since reset (sampled every ``sample_period``)."""
        return self._yaw_unwrapped

    def tracked_bodies(self, rng: np.random.Generator | None = None) -> list[BodyPose]:
        """Poses of the 3 tracked motor struts, with tracking noise if the noise model has it.

        The noise comes from ``rng`` when given (e.g. one seeded per frame), else from the
        trial's tracking generator (seeded at :meth:`reset`).
        """
        d, noise = self.data, self._noise
        track = self._track_rng if rng is None else rng
        out = []
        for name, bid in zip(self._config.body_names, self._body_ids, strict=True):
            pos = d.xpos[bid].copy()
            rot = d.xmat[bid].reshape(3, 3).copy()
            if noise.tracking_noise_m > 0:
                pos += track.normal(0.0, noise.tracking_noise_m, 3)
            if noise.tracking_noise_rad > 0:
                rotvec = track.normal(0.0, noise.tracking_noise_rad, 3)
                angle = float(np.linalg.norm(rotvec))
                quat = np.empty(4)
                mujoco.mju_axisAngle2Quat(quat, rotvec / max(angle, 1e-12), angle)
                dr = np.empty(9)
                mujoco.mju_quat2Mat(dr, quat)
                rot = dr.reshape(3, 3) @ rot
            out.append(BodyPose(name=name, position=pos, rotation=rot))
        return out

    def robot_pose(self) -> tuple[np.ndarray, float]:
        """Ground truth: centroid of the 3 tracked struts (m) and yaw of the reference strut."""
        centroid = self.data.xpos[self._body_ids].mean(axis=0).copy()
        return centroid, self._ref_yaw()


_CACHE: dict[PhysicsConfig, TensegrityPhysics] = {}


def evaluate(
    p: Sequence[int] | np.ndarray,
    duration: float = 10.0,
    seed: int = 0,
    noise: NoiseModel | None = None,
    config: PhysicsConfig | None = None,
    physics: TensegrityPhysics | None = None,
) -> TrialOutcome:
    """Run one trial of command ``p`` for ``duration`` s and return its behaviour.

    ``physics`` is reused as is (never rebuilt); without it a per-process cached instance for
    ``config`` is used. ``noise=None`` means the given physics' own noise model, or the default
    ``NoiseModel()`` for the cached instance.
    A PhysicsFault gives ``ok=False`` with the reason; bad ``p`` or ``duration`` raise ValueError.
    """
    if not math.isfinite(duration) or duration <= 0:
        msg = f"duration must be finite and > 0, got {duration!r}"
        raise ValueError(msg)
    if physics is None:
        cfg = config if config is not None else PhysicsConfig()
        physics = _CACHE.get(cfg)
        if physics is None:
            physics = _CACHE[cfg] = TensegrityPhysics(cfg, NoiseModel(), seed)
        trial_noise = noise if noise is not None else NoiseModel()
    else:
        if config is not None and config != physics.config:
            msg = "config differs from the given physics' config; pass one or the other"
            raise ValueError(msg)
        trial_noise = noise if noise is not None else physics.noise
    saved_noise = physics.noise
    physics.noise = trial_noise
    try:
        physics.reset(seed)
        physics.set_speeds(p)
        c0, _ = physics.robot_pose()
        psi0 = physics.unwrapped_yaw
        try:
            physics.step(duration)
        except PhysicsFault as exc:
            return TrialOutcome(
                dx=0.0, dy=0.0, dpsi=0.0, ok=False, message=str(exc), duration=physics.time
            )
        c1, _ = physics.robot_pose()
        dpsi = _wrap(physics.unwrapped_yaw - psi0)
        c, s = math.cos(psi0), math.sin(psi0)
        ddx, ddy = float(c1[0] - c0[0]), float(c1[1] - c0[1])
        return TrialOutcome(
            dx=c * ddx + s * ddy,
            dy=-s * ddx + c * ddy,
            dpsi=dpsi,
            ok=True,
            message="",
            duration=physics.time,
        )
    finally:
        physics.noise = saved_noise
