"""Named simulated robots: physical parameters and noise model, selected by name (ROS-free).

A robot is a :class:`~tensegrity_sim.physics.PhysicsConfig` (with its
:class:`~tensegrity_sim.model.ModelSpec`) and a :class:`~tensegrity_sim.physics.NoiseModel`
(its ``noise: default``). ``v1`` is the first simulated robot (the code defaults, bit-identical
to every result measured on it); other robots are JSON files in this package's ``robots/``
folder (written by the ``calibrate`` command), or any such file given by path.

File format ``tensegrity_sim.robot/1``::

    {"format": "tensegrity_sim.robot/1", "name": "paper2020", "description": "...",
     "parameters": {"dead_zone": 150, "max_hz": 55.0, "friction": 0.9, ...},
     "fit": {...what the calibration measured, informational...}}

``parameters`` maps the names of :data:`PARAMETERS` to values; every name not given keeps the
``v1`` value. A name outside :data:`PARAMETERS`, or a value outside its physical range, is a
ValueError naming it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tensegrity_sim.model import ModelSpec
from tensegrity_sim.physics import NoiseModel, PhysicsConfig

FORMAT = "tensegrity_sim.robot/1"
ROBOT_DIR = Path(__file__).resolve().parent / "robots"
BUILTIN = "v1"
#: The robot every command and test uses unless told otherwise: ``v1`` calibrated to the paper's
#: random-trial figures (issue 22; ``robots/paper2020.json``). ``v1`` stays selectable by name.
DEFAULT_ROBOT = "paper2020"


@dataclass(frozen=True)
class Parameter:
    """One physical parameter: where it lives, its physical range and unit."""

    name: str
    owner: str  # "physics" (PhysicsConfig), "model" (ModelSpec) or "noise" (NoiseModel)
    field: str  # field of the owner; motor_gain_k is PhysicsConfig.motor_gains[k - 1]
    low: float
    high: float
    unit: str
    integer: bool = False
    doc: str = ""


#: Every parameter a robot file (and the calibration) may set, with its physical range.
PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in (
        Parameter("dead_zone", "physics", "dead_zone", 0, 250, "command", True,
                  "commands below this stall the motor"),
        Parameter("min_hz", "physics", "min_hz", 5.0, 80.0, "Hz", doc="frequency at the dead zone's edge"),
        Parameter("max_hz", "physics", "max_hz", 20.0, 150.0, "Hz", doc="frequency at command 255"),
        Parameter("speed_curve", "physics", "speed_curve", 0.2, 5.0, "",
                  doc="exponent of the command-to-frequency curve (1 linear)"),
        Parameter("supply_sag", "physics", "supply_sag", 0.0, 0.4, "",
                  doc="frequency lost per other running motor (battery sag)"),
        Parameter("motor_gain_1", "physics", "motor_gains", 0.2, 1.5, "", doc="motor 1's frequency factor"),
        Parameter("motor_gain_2", "physics", "motor_gains", 0.2, 1.5, "", doc="motor 2's frequency factor"),
        Parameter("motor_gain_3", "physics", "motor_gains", 0.2, 1.5, "", doc="motor 3's frequency factor"),
        Parameter("rotor_mass", "model", "rotor_mass", 0.0005, 0.012, "kg", doc="eccentric mass"),
        Parameter("rotor_eccentricity", "model", "rotor_eccentricity", 0.0005, 0.008, "m",
                  doc="eccentric mass's offset from the rotor axis"),
        Parameter("tendon_stiffness", "model", "tendon_stiffness", 500.0, 20000.0, "N/m"),
        Parameter("tendon_damping", "model", "tendon_damping", 0.1, 30.0, "N·s/m"),
        Parameter("friction", "model", "friction", 0.1, 2.0, "", doc="strut-floor sliding friction"),
        Parameter("timestep", "model", "timestep", 0.0002, 0.002, "s", doc="integration step"),
        Parameter("pose_jitter_m", "noise", "pose_jitter_m", 0.0, 0.05, "m"),
        Parameter("yaw_jitter_rad", "noise", "yaw_jitter_rad", 0.0, 0.5, "rad"),
        Parameter("friction_spread", "noise", "friction_spread", 0.0, 0.3, "",
                  doc="relative std of each strut's friction per trial"),
        Parameter("motor_speed_spread", "noise", "motor_speed_spread", 0.0, 0.2, "",
                  doc="relative std of each motor's speed per trial"),
    )
}  # fmt: skip


def check_parameter(name: str, value: Any) -> float:
    """``value`` as a float inside ``name``'s physical range; ValueError naming the problem."""
    spec = PARAMETERS.get(name)
    if spec is None:
        raise ValueError(f"unknown robot parameter {name!r}; known: {sorted(PARAMETERS)}")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"robot parameter {name} must be a finite number, got {value!r}")
    if not spec.low <= value <= spec.high:
        raise ValueError(
            f"robot parameter {name} = {value!r} is outside its physical range "
            f"{spec.low:g}..{spec.high:g} {spec.unit}".rstrip()
        )
    if spec.integer and value != int(value):
        raise ValueError(f"robot parameter {name} must be an integer, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Robot:
    """A named robot: physics settings and its default noise model."""

    name: str
    config: PhysicsConfig
    noise: NoiseModel
    description: str = ""
    fit: Mapping[str, Any] = dataclasses.field(default_factory=dict, compare=False)

    def physics_config(self, **overrides: Any) -> PhysicsConfig:
        """The robot's PhysicsConfig with simulation-only fields replaced (body_names...)."""
        return dataclasses.replace(self.config, **overrides)

    def parameters(self) -> dict[str, float]:
        """Every :data:`PARAMETERS` value of this robot."""
        return parameters_of(self.config, self.noise)


def parameters_of(config: PhysicsConfig, noise: NoiseModel) -> dict[str, float]:
    """The :data:`PARAMETERS` values of a config and noise model."""
    out: dict[str, float] = {}
    for name, p in PARAMETERS.items():
        owner: Any = {"physics": config, "model": config.model, "noise": noise}[p.owner]
        v = getattr(owner, p.field)
        if p.field == "motor_gains":
            v = v[int(name[-1]) - 1]
        out[name] = float(v)
    return out


def build(parameters: Mapping[str, Any], base: PhysicsConfig | None = None,
          base_noise: NoiseModel | None = None) -> tuple[PhysicsConfig, NoiseModel]:  # fmt: skip
    """PhysicsConfig and NoiseModel of ``base`` (v1) with ``parameters`` set (validated)."""
    config = base if base is not None else PhysicsConfig()
    noise = base_noise if base_noise is not None else NoiseModel()
    phys: dict[str, Any] = {}
    model: dict[str, Any] = {}
    nz: dict[str, Any] = {}
    gains = list(config.motor_gains)
    for name, value in parameters.items():
        v = check_parameter(name, value)
        p = PARAMETERS[name]
        if p.field == "motor_gains":
            gains[int(name[-1]) - 1] = v
            continue
        target = {"physics": phys, "model": model, "noise": nz}[p.owner]
        target[p.field] = int(v) if p.integer else v
    phys["motor_gains"] = (gains[0], gains[1], gains[2])
    if phys["motor_gains"] == config.motor_gains:
        del phys["motor_gains"]
    spec: ModelSpec = dataclasses.replace(config.model, **model) if model else config.model
    if phys.get("min_hz", config.min_hz) > phys.get("max_hz", config.max_hz):
        raise ValueError(
            f"robot parameters: min_hz {phys.get('min_hz', config.min_hz)} exceeds max_hz "
            f"{phys.get('max_hz', config.max_hz)}"
        )
    return (dataclasses.replace(config, model=spec, **phys),
            dataclasses.replace(noise, **nz) if nz else noise)  # fmt: skip


def robot_from_dict(d: Mapping[str, Any], where: str = "robot") -> Robot:
    """A robot from its file's mapping; ValueError naming what is wrong."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    if d.get("format") != FORMAT:
        raise ValueError(f"{where}: format must be {FORMAT!r}, got {d.get('format')!r}")
    unknown = sorted(set(d) - {"format", "name", "description", "parameters", "fit"})
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}")
    name = d.get("name")
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"{where}: name must be an identifier, got {name!r}")
    params = d.get("parameters")
    if not isinstance(params, Mapping):
        raise ValueError(f"{where}: parameters must be an object of name: value")
    try:
        config, noise = build(params)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    fit = d.get("fit") or {}
    return Robot(name, config, noise, str(d.get("description", "")), dict(fit))


def robot_to_dict(robot: Robot) -> dict[str, Any]:
    """The file mapping of a robot (only the parameters that differ from v1)."""
    v1 = parameters_of(PhysicsConfig(), NoiseModel())
    mine = robot.parameters()
    params = {
        k: (int(v) if PARAMETERS[k].integer else v) for k, v in mine.items() if v != v1[k]
    }
    return {"format": FORMAT, "name": robot.name, "description": robot.description,
            "parameters": params, "fit": dict(robot.fit)}  # fmt: skip


def robot_names() -> list[str]:
    """Every named robot: ``v1`` and the files in the package's ``robots/`` folder."""
    files = sorted(p.stem for p in ROBOT_DIR.glob("*.json")) if ROBOT_DIR.is_dir() else []
    return [BUILTIN, *[f for f in files if f != BUILTIN]]


def load_robot(name: str = DEFAULT_ROBOT) -> Robot:
    """The robot called ``name`` (see :func:`robot_names`) or in the JSON file at path ``name``."""
    if name == BUILTIN:
        return Robot(BUILTIN, PhysicsConfig(), NoiseModel(),
                     "the first simulated robot (before the calibration of issue 22)")  # fmt: skip
    if not isinstance(name, str) or not name:
        raise ValueError(f"robot must be a name {robot_names()} or a .json path, got {name!r}")
    path = Path(name)
    if name.isidentifier():
        path = ROBOT_DIR / f"{name}.json"
        if not path.is_file():
            raise ValueError(f"unknown robot {name!r}; known: {robot_names()} (or a .json path)")
    elif not path.is_file():
        raise ValueError(f"robot file {name!r} does not exist")
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"robot file {path}: cannot read it: {exc}") from None
    return robot_from_dict(data, str(path))
