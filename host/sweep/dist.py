"""Distribution files: random plants around a base plant, drawn deterministically.

A distribution file has the sections and keys of a plant file (host/plant.py's
PLANT_SCHEMA).  Each value is a number (fixed) or an inline table ``{uniform = [lo, hi]}``,
``{normal = [mean, sd]}`` or ``{loguniform = [lo, hi]}``; the pair-valued keys
(deadzone_us, saturation_us, gain_n_per_us) are arrays of two such values.  Keys left out
take the base plant's values (host/plants/paper_vehicle.toml).  ``[environment] seed`` is
not allowed: every plant gets its own, derived from (seed, i).

Plant i is a pure function of (file, seed, i): each drawn key has its own numpy
SeedSequence([seed, i, attempt, crc32(key)]), so neither the order of the file, the other
keys, N nor the executor changes it.  A draw that makes an invalid plant (e.g. a dead-zone
not strictly inside saturation) is redrawn whole with attempt + 1, up to MAX_ATTEMPTS.
A normal draw is truncated to mean +- 5 sd (redrawn outside it).
"""
from __future__ import annotations

import copy
import hashlib
import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.profile import ProfileError, read_toml, resolve
from host.plant import PLANT_DIR, PLANT_SCHEMA, PlantParams, load_plant, plant_from_dict

SWEEP_DIR = PLANT_DIR / "sweeps"
KINDS = ("uniform", "normal", "loguniform")
PAIR_KINDS = ("pair", "list_pos")
MAX_ATTEMPTS = 100
NORMAL_TRUNC_SD = 5.0


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Leaf:
    """One drawn quantity: section, key, index in a pair (or None), and its value or distribution."""

    section: str | None
    key: str
    index: int | None
    kind: str            # "fixed" or one of KINDS
    args: tuple

    @property
    def column(self) -> str:
        base = f"{self.section}.{self.key}" if self.section else self.key
        return base if self.index is None else f"{base}[{self.index}]"


def _check_value(where: str, domain: str, v, src: str) -> Leaf | tuple:
    def bad(msg):
        return ProfileError(f"{src}: {where} {msg}")

    if _num(v):
        if domain == "pos" and not v > 0 or domain in ("nonneg",) and v < 0:
            raise bad(f"must be {'> 0' if domain == 'pos' else '>= 0'} (got {v!r})")
        return ("fixed", (float(v),))
    if not isinstance(v, dict):
        raise bad(f"must be a number or a table like {{uniform = [lo, hi]}} (got {v!r})")
    if len(v) != 1:
        raise bad(f"must name exactly one distribution, one of {', '.join(KINDS)} (got {sorted(v)})")
    (kind, args), = v.items()
    if kind not in KINDS:
        raise bad(f"unknown distribution {kind!r}; use one of {', '.join(KINDS)}")
    if not (isinstance(args, list) and len(args) == 2 and all(_num(a) for a in args)):
        raise bad(f"{kind} needs two finite numbers, e.g. {{{kind} = [1.0, 2.0]}} (got {args!r})")
    a, b = float(args[0]), float(args[1])
    if kind in ("uniform", "loguniform"):
        if a > b:
            raise bad(f"{kind} = [lo, hi] needs lo <= hi (got [{a!r}, {b!r}]); swap the bounds")
        if kind == "loguniform" and not a > 0:
            raise bad(f"loguniform needs lo > 0 (got {a!r}); use uniform for ranges reaching 0")
        lo = a
    else:
        if b < 0:
            raise bad(f"normal = [mean, sd] needs sd >= 0 (got {b!r})")
        lo = a - NORMAL_TRUNC_SD * b
    if domain == "pos" and not lo > 0:
        raise bad(f"must stay > 0, but the range reaches {lo!r}; raise the lower bound")
    if domain == "nonneg" and lo < 0:
        raise bad(f"must stay >= 0, but the range reaches {lo!r}; raise the lower bound")
    return (kind, (a, b))


class Distribution:
    """A validated distribution file: `plant(seed, i)` draws plant i."""

    def __init__(self, data: dict, src: str, text: str = ""):
        self.src = src
        self.sha256 = hashlib.sha256(text.encode()).hexdigest()
        self.text = text
        self.name = data.get("name", Path(src).stem)
        if not isinstance(self.name, str) or not self.name:
            raise ProfileError(f"{src}: name must be a non-empty string")
        self.base = load_plant("paper_vehicle")
        self.leaves: list[Leaf] = []
        for sec in data:
            if sec == "name":
                continue
            if sec not in PLANT_SCHEMA or not isinstance(PLANT_SCHEMA[sec], dict):
                raise ProfileError(f"{src}: unknown key {sec}; known sections: "
                                   f"{', '.join(k for k, v in PLANT_SCHEMA.items() if isinstance(v, dict))}")
            if not isinstance(data[sec], dict):
                raise ProfileError(f"{src}: [{sec}] must be a table")
            for key, v in data[sec].items():
                where = f"[{sec}] {key}"
                if key not in PLANT_SCHEMA[sec]:
                    raise ProfileError(f"{src}: unknown key {where}; known keys here: {', '.join(sorted(PLANT_SCHEMA[sec]))}")
                dom = PLANT_SCHEMA[sec][key]
                if (sec, key) == ("environment", "seed"):
                    raise ProfileError(f"{src}: {where} is derived per plant from --seed; remove it")
                if dom == "pos_int":
                    if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                        raise ProfileError(f"{src}: {where} must be a fixed positive integer (got {v!r})")
                    self.leaves.append(Leaf(sec, key, None, "fixed", (v,)))
                elif dom in PAIR_KINDS:
                    if not (isinstance(v, list) and len(v) == 2):
                        raise ProfileError(f"{src}: {where} must be an array of two values, each a number or "
                                           f"a distribution table (got {v!r})")
                    edom = "pos" if dom == "list_pos" else "num"
                    for j, x in enumerate(v):
                        kind, args = _check_value(f"{where}[{j}]", edom, x, src)
                        self.leaves.append(Leaf(sec, key, j, kind, args))
                elif dom in ("num", "pos", "nonneg"):
                    kind, args = _check_value(where, dom, v, src)
                    self.leaves.append(Leaf(sec, key, None, kind, args))
                else:
                    raise ProfileError(f"{src}: {where} cannot be drawn; remove it from the distribution")
        self.leaves.sort(key=lambda lf: (list(PLANT_SCHEMA).index(lf.section), list(PLANT_SCHEMA[lf.section]).index(lf.key),
                                         lf.index or 0))
        if not self.leaves:
            raise ProfileError(f"{src}: no plant quantities (only a name, or nothing): nothing to sweep; give at least "
                               "one, e.g. [vehicle] mass_kg = {uniform = [5.0, 9.0]} (docs/sweep.md)")

    def columns(self) -> list[str]:
        """CSV column names of the drawn (non-fixed) quantities, in schema order."""
        return [lf.column for lf in self.leaves if lf.kind != "fixed"]

    @staticmethod
    def _draw(lf: Leaf, seed: int, i: int, attempt: int) -> float:
        if lf.kind == "fixed":
            return lf.args[0]
        ss = np.random.SeedSequence([seed, i, attempt, zlib.crc32(lf.column.encode())])
        rng = np.random.Generator(np.random.PCG64(ss))
        a, b = lf.args
        if lf.kind == "uniform":
            return float(a + (b - a) * rng.random())
        if lf.kind == "loguniform":
            return float(math.exp(math.log(a) + (math.log(b) - math.log(a)) * rng.random()))
        for _ in range(1000):
            x = float(a + b * rng.standard_normal())
            if abs(x - a) <= NORMAL_TRUNC_SD * b:
                return x
        return a  # pragma: no cover - probability zero

    @staticmethod
    def env_seed(seed: int, i: int) -> int:
        """Plant i's [environment] seed (noise and phases), derived from (seed, i)."""
        return int(np.random.SeedSequence([seed, i, 0x5EED]).generate_state(1, dtype=np.uint32)[0])

    def plant_dict(self, seed: int, i: int) -> tuple[dict, int]:
        """Plant i as a plant-file dict, and the attempt that gave a valid plant."""
        if seed < 0 or i < 0:
            raise ProfileError("--seed and plant indices must be >= 0")
        for attempt in range(MAX_ATTEMPTS):
            data = copy.deepcopy(self.base.raw)
            data["name"] = f"{self.name}-s{seed}-{i}"
            for lf in self.leaves:
                x = self._draw(lf, seed, i, attempt)
                if lf.index is None:
                    data[lf.section][lf.key] = x
                else:
                    data[lf.section][lf.key][lf.index] = x
            data["environment"]["seed"] = self.env_seed(seed, i)
            try:
                plant_from_dict(data, src=data["name"])
            except ProfileError:
                continue
            return data, attempt
        raise ProfileError(f"{self.src}: plant {i} (seed {seed}) is invalid in {MAX_ATTEMPTS} draws; "
                           "check that the dead-zone ranges lie inside the saturation ranges")

    def plant(self, seed: int, i: int) -> PlantParams:
        data, _ = self.plant_dict(seed, i)
        return plant_from_dict(data, src=data["name"])


def load_distribution(path_or_name: str | Path) -> Distribution:
    """Read and validate a distribution file (path or a bundled name in host/plants/sweeps)."""
    path = resolve(path_or_name, SWEEP_DIR, "distribution")
    data = read_toml(path, "distribution")
    return Distribution(data, path.name, path.read_text())


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def plant_toml(data: dict, comment: str = "") -> str:
    """A plant file's text for `data` (floats written with repr: read back bit for bit)."""
    out = [f"# {comment}"] if comment else []
    out.append(f"name = {_toml_value(data['name'])}")
    for sec, vals in data.items():
        if isinstance(vals, dict):
            out += ["", f"[{sec}]"] + [f"{k} = {_toml_value(v)}" for k, v in vals.items()]
    return "\n".join(out) + "\n"
