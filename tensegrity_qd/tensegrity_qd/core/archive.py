"""The MAP-Elites archive of Doney et al. 2020 on top of pyribs' GridArchive, ROS-free.

Grid: 12 x 12 x 6 bins over dX, dY in [-0.36, 0.36] m and dPsi in [-pi, pi] rad. pyribs
stores float solutions and clips out-of-range measures into edge cells; the exact integer
parameters ``p``, the trial id and an out-of-bounds flag are kept as extra fields, and the
raw (unclipped) behavior is kept as the cell's measures.

Fitness normalisation (decision, see ``fitness``): each term ``|dX|/X``, ``|dY|/Y``,
``|dPsi|/Psi`` is clipped to 0..1 and the terms are **summed (0..3)** by default
(``fitness_mode="sum"``); ``fitness_mode="mean"`` divides by 3 (0..1). Evidence for the
sum: Table I reports a mean fitness of .97 over 83 unique mutation-phase behaviours; with a
0..1 mean that needs nearly every term > .9, i.e. only the 8 corner cells of the 12x12x6
grid, which cannot hold 83 elites; as a 0..3 sum, .97 is about a third of each bound, the
size of behaviours a 10 s trial produces. It also matches ``TrialRecord.fitness`` (0..3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

FITNESS_MODES = ("sum", "mean")


def _tuple_of(value: Any, n: int, kind: type, name: str) -> tuple[Any, ...]:
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"grid {name} must be a sequence of {n} numbers, got {value!r}") from None
    if len(items) != n:
        raise ValueError(f"grid {name} must have {n} entries, got {len(items)}: {value!r}")
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"grid {name} entries must be numbers, got {v!r}")
        if kind is int and (not float(v).is_integer()):
            raise ValueError(f"grid {name} entries must be integers, got {v!r}")
        out.append(kind(v))
    return tuple(out)


@dataclass(frozen=True)
class GridSpec:
    """Grid and fitness definition (metres, radians).

    ``fitness_norm`` holds the per-term normalisers (X, Y, Psi); None means the largest
    absolute grid bound per dimension (0.36 m, 0.36 m, pi rad for the paper's grid).
    """

    bins: tuple[int, int, int] = (12, 12, 6)
    lower: tuple[float, float, float] = (-0.36, -0.36, -math.pi)
    upper: tuple[float, float, float] = (0.36, 0.36, math.pi)
    fitness_mode: str = "sum"
    fitness_norm: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        """Validate and normalise types."""
        object.__setattr__(self, "bins", _tuple_of(self.bins, 3, int, "bins"))
        object.__setattr__(self, "lower", _tuple_of(self.lower, 3, float, "lower"))
        object.__setattr__(self, "upper", _tuple_of(self.upper, 3, float, "upper"))
        if any(b < 1 for b in self.bins):
            raise ValueError(f"grid bins must be positive, got {self.bins}")
        if any(not (math.isfinite(lo) and math.isfinite(hi) and lo < hi)
               for lo, hi in zip(self.lower, self.upper, strict=True)):  # fmt: skip
            raise ValueError(f"grid bounds need lower < upper, got {self.lower} .. {self.upper}")
        if self.fitness_mode not in FITNESS_MODES:
            raise ValueError(
                f"unknown fitness_mode {self.fitness_mode!r}; expected one of {FITNESS_MODES}"
            )
        if self.fitness_norm is not None:
            norm = _tuple_of(self.fitness_norm, 3, float, "fitness_norm")
            if any(not (math.isfinite(v) and v > 0) for v in norm):
                raise ValueError(f"fitness_norm entries must be positive, got {norm}")
            object.__setattr__(self, "fitness_norm", norm)

    @property
    def cells(self) -> int:
        """Number of bins."""
        return int(np.prod(self.bins))

    @property
    def norm(self) -> tuple[float, float, float]:
        """Per-term fitness normalisers."""
        if self.fitness_norm is not None:
            return self.fitness_norm
        a, b, c = (max(abs(lo), abs(hi)) for lo, hi in zip(self.lower, self.upper, strict=True))
        return (a, b, c)

    @property
    def fitness_max(self) -> float:
        """Largest possible fitness (3 for "sum", 1 for "mean")."""
        return 3.0 if self.fitness_mode == "sum" else 1.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping."""
        d = asdict(self)
        d["bins"], d["lower"], d["upper"] = list(self.bins), list(self.lower), list(self.upper)
        d["fitness_norm"] = None if self.fitness_norm is None else list(self.fitness_norm)
        return d

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> GridSpec:
        """Build from a mapping; unknown keys raise ValueError naming them."""
        known = {"bins", "lower", "upper", "fitness_mode", "fitness_norm"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown grid key(s): {unknown}; known: {sorted(known)}")
        return cls(**dict(d))


PAPER_GRID = GridSpec()


def fitness(dx: float, dy: float, dpsi: float, spec: GridSpec = PAPER_GRID) -> float:
    """Paper fitness: each of |dX|/X, |dY|/Y, |dPsi|/Psi clipped to 0..1, summed (or mean)."""
    nx, ny, npsi = spec.norm
    terms = (min(abs(dx) / nx, 1.0), min(abs(dy) / ny, 1.0), min(abs(dpsi) / npsi, 1.0))
    total = sum(terms)
    return total if spec.fitness_mode == "sum" else total / 3.0


@dataclass(frozen=True)
class AddResult:
    """Outcome of offering one behavior to the archive."""

    bin: int
    bin_index: tuple[int, int, int]
    fitness: float
    new_elite: bool
    out_of_bounds: bool
    improved: bool = False  # replaced a less fit elite (new_elite and the bin was filled)


@dataclass(frozen=True)
class EliteEntry:
    """The elite of one bin."""

    bin: int
    bin_index: tuple[int, int, int]
    parameters: tuple[int, int, int]
    dx: float
    dy: float
    dpsi: float
    fitness: float
    trial_id: int
    out_of_bounds: bool = False


@dataclass(frozen=True)
class ArchiveStats:
    """Archive summary (fields of tensegrity_msgs/ArchiveStatus)."""

    elites: int
    cells: int
    coverage: float
    qd_score: float
    fitness_max: float
    fitness_mean: float
    trials: int = 0  # behaviors offered so far


def _check_parameters(parameters: Sequence[int]) -> tuple[int, int, int]:
    p = tuple(parameters)
    if len(p) != 3:
        raise ValueError(f"parameters must be 3 motor speeds, got {parameters!r}")
    out = []
    for v in p:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) <= 255:
            raise ValueError(f"parameters must be integers 0..255, got {parameters!r}")
        out.append(int(v))
    return (out[0], out[1], out[2])


class Archive:
    """12 x 12 x 6 MAP-Elites archive with integer parameters (wraps ribs GridArchive)."""

    def __init__(self, spec: GridSpec = PAPER_GRID) -> None:
        """Create an empty archive on ``spec``."""
        self.spec = spec
        self.trials = 0
        from ribs.archives import GridArchive  # pyribs imports slowly: only when an archive is made

        self._grid = GridArchive(
            solution_dim=3,
            dims=spec.bins,
            ranges=list(zip(spec.lower, spec.upper, strict=True)),
            seed=0,
            extra_fields={
                "parameters": ((3,), np.int32),
                "trial_id": ((), np.int64),
                "out_of_bounds": ((), np.bool_),
            },
        )

    def __len__(self) -> int:
        return len(self._grid)

    # -- indexing -------------------------------------------------------------------------
    def index(self, dx: float, dy: float, dpsi: float) -> tuple[int, tuple[int, int, int], bool]:
        """Flat bin, per-dimension bin index and out-of-bounds flag of a behavior."""
        b = np.array([dx, dy, dpsi], dtype=np.float64)
        if not np.isfinite(b).all():
            raise ValueError(f"behavior must be finite, got ({dx}, {dy}, {dpsi})")
        flat = int(self._grid.index_of_single(b))
        gi = self._grid.int_to_grid_index([flat])[0]
        oob = bool(np.any(b < self._grid.lower_bounds) or np.any(b > self._grid.upper_bounds))
        return flat, (int(gi[0]), int(gi[1]), int(gi[2])), oob

    def flat_index(self, bin_index: Sequence[int]) -> int:
        """Flat bin of a per-dimension bin index (ValueError if outside the grid)."""
        bi = tuple(int(v) for v in bin_index)
        if len(bi) != 3 or any(not 0 <= v < n for v, n in zip(bi, self.spec.bins, strict=True)):
            raise ValueError(f"bin_index {tuple(bin_index)} outside the grid {self.spec.bins}")
        return int(self._grid.grid_to_int_index([bi])[0])

    # -- writing --------------------------------------------------------------------------
    def add(
        self,
        parameters: Sequence[int],
        dx: float,
        dy: float,
        dpsi: float,
        trial_id: int,
    ) -> AddResult:
        """Offer a behavior: replaces the bin's elite when empty or strictly fitter.

        Out-of-range behaviors go to the edge bin and are flagged ``out_of_bounds``.
        """
        p = _check_parameters(parameters)
        flat, bi, oob = self.index(dx, dy, dpsi)
        f = fitness(dx, dy, dpsi, self.spec)
        info = self._grid.add_single(
            np.array(p, dtype=np.float64),
            f,
            np.array([dx, dy, dpsi], dtype=np.float64),
            parameters=np.array(p, dtype=np.int32),
            trial_id=int(trial_id),
            out_of_bounds=oob,
        )
        self.trials += 1
        status = int(info["status"])
        return AddResult(flat, bi, f, status > 0, oob, status == 1)

    # -- reading --------------------------------------------------------------------------
    @staticmethod
    def _entry(data: Mapping[str, Any], grid: Any, k: int) -> EliteEntry:
        gi, pr, m = grid[k], data["parameters"][k], data["measures"][k]
        return EliteEntry(
            bin=int(data["index"][k]),
            bin_index=(int(gi[0]), int(gi[1]), int(gi[2])),
            parameters=(int(pr[0]), int(pr[1]), int(pr[2])),
            dx=float(m[0]),
            dy=float(m[1]),
            dpsi=float(m[2]),
            fitness=float(data["objective"][k]),
            trial_id=int(data["trial_id"][k]),
            out_of_bounds=bool(data["out_of_bounds"][k]),
        )

    def _select(self, which: str | int) -> list[EliteEntry]:
        """Elites from pyribs' public ``data()``: "all" sorted by bin, or one flat bin."""
        if len(self._grid) == 0:
            return []
        data = self._grid.data()
        idx = np.asarray(data["index"])
        if which == "all":
            ks = [int(k) for k in np.argsort(idx)]
        else:
            ks = [int(k) for k in np.flatnonzero(idx == which)]
        if not ks:
            return []
        grid = self._grid.int_to_grid_index(idx)
        return [self._entry(data, grid, k) for k in ks]

    def _sorted_bins(self) -> list[int]:
        return sorted(int(i) for i in self._grid.data("index")) if len(self._grid) else []

    def elite(self, bin_index: Sequence[int] | int) -> EliteEntry | None:
        """Elite of a bin (per-dimension index, or flat int); None when empty."""
        if isinstance(bin_index, (int, np.integer)):
            flat = int(bin_index)
            if not 0 <= flat < self.spec.cells:
                raise ValueError(f"flat bin {flat} outside 0..{self.spec.cells - 1}")
        else:
            flat = self.flat_index(bin_index)
        got = self._select(flat)
        return got[0] if got else None

    def elites(self) -> list[EliteEntry]:
        """Every elite, sorted by flat bin."""
        return self._select("all")

    def nearest(self, dx: float, dy: float, dpsi: float) -> EliteEntry | None:
        """Elite whose behavior is nearest in normalised behavior space (None when empty).

        Each dimension is divided by its grid range; dPsi distances are taken around the
        circle (shortest way).
        """
        es = self.elites()
        if not es:
            return None
        span = np.subtract(self.spec.upper, self.spec.lower)
        b = np.array([[e.dx, e.dy, e.dpsi] for e in es])
        diff = b - np.array([dx, dy, dpsi])
        diff[:, 2] = np.remainder(diff[:, 2] + math.pi, 2 * math.pi) - math.pi
        d2 = ((diff / span) ** 2).sum(axis=1)
        return es[int(np.argmin(d2))]

    def sample_elite(self, rng: np.random.Generator) -> EliteEntry:
        """Elite chosen uniformly (deterministic given ``rng``); IndexError when empty."""
        bins = self._sorted_bins()
        if not bins:
            raise IndexError("cannot sample an elite from an empty archive")
        got = self._select(bins[int(rng.integers(len(bins)))])
        return got[0]

    @property
    def stats(self) -> ArchiveStats:
        """Elites, cells, coverage, QD score, best and mean elite fitness, trials offered."""
        es = self.elites()
        fs = [e.fitness for e in es]
        n = len(fs)
        cells = self.spec.cells
        return ArchiveStats(
            elites=n,
            cells=cells,
            coverage=n / cells,
            qd_score=float(sum(fs)),
            fitness_max=float(max(fs)) if fs else 0.0,
            fitness_mean=float(sum(fs) / n) if fs else 0.0,
            trials=self.trials,
        )

    # -- persistence ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready state (spec, trials offered, elites)."""
        return {
            "spec": self.spec.to_dict(),
            "trials": self.trials,
            "elites": [
                {
                    "parameters": list(e.parameters),
                    "dx": e.dx,
                    "dy": e.dy,
                    "dpsi": e.dpsi,
                    "trial_id": e.trial_id,
                }
                for e in self.elites()
            ],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Archive:
        """Inverse of ``to_dict`` (bins, fitness and flags are recomputed)."""
        try:
            archive = cls(GridSpec.from_mapping(d["spec"]))
            for e in d["elites"]:
                r = archive.add(e["parameters"], e["dx"], e["dy"], e["dpsi"], e["trial_id"])
                if not r.new_elite:
                    raise ValueError(f"two stored elites share bin {r.bin_index}")
            archive.trials = int(d["trials"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed archive state: {exc!r}") from exc
        return archive

    def copy(self) -> Archive:
        """Independent copy."""
        return Archive.from_dict(self.to_dict())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Archive):
            return NotImplemented
        return self.spec == other.spec and self.elites() == other.elites()

    __hash__ = None  # type: ignore[assignment]
