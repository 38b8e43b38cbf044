"""Sweep files: a base scenario, fixed overrides, grid and random axes over dotted scenario fields.

A sweep file is TOML::

    scenario = "experiment-two-sine"       # packaged name or .toml path (relative to the sweep file)
    description = "..."                    # optional
    [set]                                  # fixed overrides for every run
    "run.stop_time" = 2.0
    [grid]                                 # full factorial: every combination of the listed values
    "controller.kind" = ["mpc", "mpc-fuzzy"]
    [random]                               # one draw per sample, from the sweep's seed
    "plant.mass_scale" = { uniform = [0.05, 0.15] }
    "plant.seed" = { integers = [0, 1000000] }
    [sweep]
    samples = 4                            # random draws per grid point (default 1)
    seed = 1                               # (default 0)

Field names are the dotted names that ``rcm-cosim run --set`` takes (``controller.mpc.q``,
``robot.fmu.damping_ratio``); quote them, as TOML reads a bare ``a.b`` as a nested table (which is
accepted too and read back as the dotted name). Distributions: ``uniform = [low, high]`` (real, low <=
x < high), ``integers = [low, high]`` (whole numbers, low <= n < high, NumPy's convention), ``normal =
[mean, std]`` and ``choice = [v1, v2, ...]`` (each value equally likely).

:func:`load_sweep` checks everything before anything runs: an unknown key, a field the scenario does
not have, a bad distribution, an empty or repeated axis, a value the scenario refuses (each grid value
and each distribution's end points are applied to the base scenario) raise :class:`SweepError` naming
the file and the line. :func:`expand` makes the runs: grid points in row-major order (the first axis
slowest), ``samples`` runs per point, run index ``point * samples + sample``.

Seeding: the draw of random axis ``name`` for sample ``j`` comes from its own generator,
``numpy.random.default_rng([seed, j, crc32(name)])``: the same for every grid point (so grid points are
compared on the same draws, as Table 1 compares its controllers seed by seed), independent of the other
axes and of the order or the place in which runs are made.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
import zlib
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path

import numpy as np

from rcm_cosim.scenario.loader import Scenario, load, replace
from rcm_cosim.scenario.schema import ScenarioError, walk

__all__ = ["DISTRIBUTIONS", "Sweep", "SweepError", "SweepRun", "draw", "expand", "load_sweep", "packaged_sweeps",
           "parse_sweep"]

#: Distributions of a ``[random]`` axis and what their parameters are.
DISTRIBUTIONS = {"uniform": "[low, high]", "integers": "[low, high]", "normal": "[mean, std]",
                 "choice": "[value, ...]"}
_TOP = ("scenario", "description", "set", "grid", "random", "sweep")
_SWEEP_KEYS = ("samples", "seed")
#: Free-form FMU tables: any variable name below them is a field (checked against the FMU when built).
_TABLES = tuple(name for name, f, _ in walk() if f.kind == "table")
_FIELDS = frozenset(name for name, _, _ in walk())


class SweepError(ScenarioError):
    """A sweep file that is malformed or names something the scenario cannot take."""


@dataclass(frozen=True)
class Sweep:
    """A checked sweep file.

    Attributes
    ----------
    name, source : str
        The file's stem and how messages name it.
    base : Scenario
        The base scenario with ``[set]`` applied.
    fixed : dict
        ``[set]``: dotted field -> value.
    grid : dict
        Dotted field -> tuple of values, in file order.
    random : dict
        Dotted field -> ``(distribution, parameters)``.
    samples, seed : int
    text : str
        The file as read (kept beside the results, compared by ``--resume``).
    overrides : dict
        The command line's fixed fields (also in ``fixed``).
    """

    name: str
    source: str
    scenario_ref: str
    base: Scenario
    fixed: dict
    grid: dict
    random: dict
    samples: int = 1
    seed: int = 0
    description: str = ""
    text: str = ""
    overrides: dict = field(default_factory=dict)

    @property
    def axes(self) -> tuple:
        """Every swept field: the grid's, then the random ones."""
        return tuple(self.grid) + tuple(self.random)

    @property
    def points(self) -> int:
        """Number of grid points (1 without a grid)."""
        return math.prod(len(v) for v in self.grid.values())

    def __len__(self) -> int:
        return self.points * self.samples


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its index, grid point, sample and the swept values (dotted field -> value)."""

    index: int
    point: int
    sample: int
    values: dict = field(default_factory=dict)

    def scenario(self, sweep: Sweep) -> Scenario:
        """The run's scenario: the base (with ``[set]``) and its swept values."""
        try:
            return replace(sweep.base, **self.values)
        except ScenarioError as exc:
            raise SweepError(f"{sweep.source}: run {self.index} ({_describe(self.values)}): {exc}") from None


def _describe(values: dict) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in values.items())


# -- where a key is written -----------------------------------------------------------------------------

_HEADER = re.compile(r"^\s*\[\s*([^\]]+?)\s*\]")
_KEY = re.compile(r"""^\s*("[^"]*"|'[^']*'|[A-Za-z0-9_.\-]+(?:\s*\.\s*[A-Za-z0-9_\-"']+)*)\s*=""")


def _unquote(key: str) -> str:
    return ".".join(p.strip().strip("\"'") for p in re.split(r"\.(?=(?:[^\"']*[\"'][^\"']*[\"'])*[^\"']*$)", key))


def line_of(text: str, section: str, key: str | None = None) -> int | None:
    """The 1-based line of ``key`` (dotted) in table ``[section]`` ("" for the top), or of the header.

    Approximate: a line scan (tomllib gives no positions), enough for the files this module reads; None
    when it is not found (a key written inside an inline table, say)."""
    current, header = "", None
    for n, line in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(line)
        if m and not line.lstrip().startswith("[["):
            current = _unquote(m.group(1))
            if current == section:
                header = n
            if key is not None and not section and current == key:
                return n  # a top-level key written as a table
            continue
        if key is None or current != section:
            continue
        k = _KEY.match(line)
        if k and _unquote(k.group(1)) == key:
            return n
    return header if key is not None or section else None


class _Where:
    """Builds messages naming the file and the line of a key."""

    def __init__(self, source: str, text: str):
        self.source, self.text = source, text

    def error(self, message: str, section: str = "", key: str | None = None) -> SweepError:
        n = line_of(self.text, section, key)
        where = f"{self.source}, line {n}" if n is not None else self.source
        what = f"[{section}] " if section else ""
        name = f"{what}{key!r}" if key is not None else (f"[{section}]" if section else "")
        return SweepError(f"{where}: {name + ': ' if name else ''}{message}")


# -- reading ------------------------------------------------------------------------------------------------

def packaged_sweeps() -> dict[str, Path]:
    """Packaged sweep files by name (``rcm_cosim/scenario/sweeps/``)."""
    root = files("rcm_cosim.scenario") / "sweeps"
    return {Path(str(p)).stem: Path(str(p)) for p in root.iterdir() if str(p).endswith(".toml")}


def load_sweep(ref, overrides: dict | None = None) -> Sweep:
    """Read and check a sweep file, by packaged name (``robustness``) or path (module docstring).

    ``overrides``: dotted fields fixed for every run after the file's ``[set]`` (the command line's
    ``--stop-time``); one the file sweeps is refused. :class:`SweepError` names the file and the line.
    """
    path = Path(str(ref))
    known = packaged_sweeps()
    if path.suffix != ".toml" and str(ref) in known:
        path = known[str(ref)]
    elif path.suffix != ".toml":
        raise SweepError(f"unknown sweep {str(ref)!r}: not a .toml file and not one of {', '.join(sorted(known))}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"sweep file {path}: cannot read: {exc}") from None
    source = f"rcm_cosim/scenario/sweeps/{path.name}" if path == known.get(path.stem) else str(path)
    return parse_sweep(text, source, relative_to=path.parent, overrides=overrides)


def parse_sweep(text: str, source: str = "<sweep>", relative_to: Path | None = None,
                overrides: dict | None = None) -> Sweep:
    """Check a sweep file's text (see :func:`load_sweep`)."""
    w = _Where(source, text)
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{source}: not valid TOML: {exc}") from None
    for key in table:
        if key not in _TOP:
            raise w.error(f"unknown key (known: {', '.join(_TOP)})", key=key)
    base = _base(w, table, relative_to)
    fixed = _fields(w, table, "set")
    base = _apply(w, base, fixed, "set")
    grid = _grid(w, table, base)
    random = _random(w, table, base)
    for name in set(grid) & set(random):
        raise w.error("is both a grid and a random axis", "random", name)
    for name in (set(grid) | set(random)) & set(fixed):
        raise w.error("is swept and also fixed in [set]", "set", name)
    overrides = dict(overrides or {})
    for name in overrides:
        if name in grid or name in random:
            raise w.error(f"is swept by this file: it cannot also be fixed by the command line ({name} = "
                          f"{overrides[name]!r})", "grid" if name in grid else "random", name)
    if overrides:
        try:
            base = replace(base, **overrides)
        except ScenarioError as exc:
            raise SweepError(f"{source}: the command line's {_describe(overrides)}: "
                             f"{_strip_source(str(exc), base.source)}") from None
        fixed = {**fixed, **overrides}
    samples, seed = _settings(w, table)
    if not grid and not random:
        raise w.error("nothing to sweep: give a [grid] or a [random] axis")
    if samples > 1 and not random:
        raise w.error(f"samples = {samples} but no [random] axis: every sample of a grid point would be the "
                      f"same run", "sweep", "samples")
    name = Path(source).stem if source != "<sweep>" else "sweep"
    return Sweep(name=name, source=source, scenario_ref=table["scenario"], base=base, fixed=fixed, grid=grid,
                 random=random, samples=samples, seed=seed, description=str(table.get("description", "")),
                 text=text, overrides=overrides)


def _base(w: _Where, table: dict, relative_to: Path | None) -> Scenario:
    ref = table.get("scenario")
    if not isinstance(ref, str) or not ref:
        raise w.error("missing or not a string: the base scenario (a packaged name or a .toml path)",
                      key="scenario")
    if ref.endswith(".toml") and relative_to is not None and not Path(ref).is_absolute():
        if (relative_to / ref).exists():
            ref = str(relative_to / ref)
    try:
        return load(ref)
    except ScenarioError as exc:
        raise w.error(str(exc), key="scenario") from None


def _flatten(node: dict, prefix: str = "", stop=None) -> dict:
    """A table's dotted leaves (``{"run": {"stop_time": 2}}`` -> ``{"run.stop_time": 2}``); ``stop(value)``
    true keeps a table as a leaf."""
    out = {}
    for k, v in node.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and not (stop and stop(v)):
            out.update(_flatten(v, f"{name}.", stop))
        else:
            out[name] = v
    return out


def _section(w: _Where, table: dict, name: str) -> dict:
    node = table.get(name, {})
    if not isinstance(node, dict):
        raise w.error(f"expected a table [{name}], got {node!r}", key=name)
    return node


def _check_field(w: _Where, section: str, dotted: str) -> None:
    if dotted in _FIELDS or any(dotted.startswith(f"{t}.") and len(dotted) > len(t) + 1 for t in _TABLES):
        return
    near = sorted(n for n in _FIELDS if n.split(".")[-1] == dotted.split(".")[-1])
    hint = f" (did you mean {', '.join(near)}?)" if near else " (the dotted names of rcm-cosim run --set)"
    raise w.error(f"unknown scenario field{hint}", section, dotted)


def _fields(w: _Where, table: dict, section: str, stop=None) -> dict:
    out = _flatten(_section(w, table, section), stop=stop)
    for dotted in out:
        _check_field(w, section, dotted)
    return out


def _apply(w: _Where, base: Scenario, over: dict, section: str) -> Scenario:
    """``base`` with ``over`` applied; a refusal names the line of the key it is about (the one the
    scenario's message names, else the first)."""
    try:
        return replace(base, **over) if over else base
    except ScenarioError as exc:
        why = _strip_source(str(exc), base.source)
        key = next((k for k in over if f"'{k}'" in why or f"'{k}[" in why), next(iter(over)))
        raise w.error(f"{_describe({key: over[key]})} refused by the scenario: {why}", section, key) from None


def _strip_source(message: str, source: str) -> str:
    """A scenario error without its leading ``FILE (with ...):`` (the sweep names the line instead)."""
    if message.startswith(source):
        rest = message[len(source):]
        if rest.startswith(" (with "):
            rest = rest[rest.find("):") + 1:]
        return rest.lstrip(": ").strip()
    return message


def _grid(w: _Where, table: dict, base: Scenario) -> dict:
    out = {}
    for name, values in _fields(w, table, "grid").items():
        if not isinstance(values, list):
            raise w.error(f"a grid axis is a list of values, got {values!r}", "grid", name)
        if not values:
            raise w.error("empty grid axis: give at least one value", "grid", name)
        if len({repr(v) for v in values}) != len(values):
            raise w.error(f"repeated value in {values!r}", "grid", name)
        for v in values:
            _apply(w, base, {name: v}, "grid")
        out[name] = tuple(values)
    return out


def _is_distribution(v) -> bool:
    """A table whose values are not tables: a distribution (or a malformed one, refused as such)."""
    return not any(isinstance(x, dict) for x in v.values())


def _random(w: _Where, table: dict, base: Scenario) -> dict:
    out = {}
    for name, spec in _fields(w, table, "random", stop=_is_distribution).items():
        kind, params = _distribution(w, name, spec)
        for v in _extremes(kind, params):
            _apply(w, base, {name: v}, "random")
        out[name] = (kind, params)
    return out


def _distribution(w: _Where, name: str, spec) -> tuple:
    known = ", ".join(f"{k} = {p}" for k, p in DISTRIBUTIONS.items())
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
        raise w.error(f"a random axis is one distribution, {{ uniform = [low, high] }}, one of: {known}; got "
                      f"{spec!r}", "random", name)
    (kind, params), = spec.items()
    bad = lambda why: w.error(f"bad distribution {kind} = {params!r}: {why}", "random", name)  # noqa: E731
    if not isinstance(params, list):
        raise bad(f"expected {DISTRIBUTIONS[kind]}")
    if kind == "choice":
        if not params:
            raise bad("no values to choose from")
        return kind, tuple(params)
    if len(params) != 2 or any(isinstance(p, bool) or not isinstance(p, (int, float)) for p in params) or not all(
            math.isfinite(p) for p in params):
        raise bad(f"expected {DISTRIBUTIONS[kind]}, two finite numbers")
    a, b = params
    if kind == "integers" and not all(isinstance(p, int) for p in params):
        raise bad("low and high must be whole numbers")
    if kind in ("uniform", "integers") and not a < b:
        raise bad(f"low = {a} must be < high = {b}")
    if kind == "normal" and not b > 0:
        raise bad(f"std = {b} must be > 0")
    return kind, (a, b)


def _extremes(kind: str, params: tuple) -> tuple:
    """Values of a distribution the base scenario must accept: its end points (a normal's mean; it has
    none, so a draw far out in a tail may still be refused, by its run)."""
    if kind == "choice":
        return params
    if kind == "uniform":  # high itself is never drawn, but a bound it crosses is the user's to see
        return (float(params[0]), float(params[1]))
    if kind == "integers":
        return (int(params[0]), int(params[1]) - 1)
    return (float(params[0]),)


def _settings(w: _Where, table: dict) -> tuple[int, int]:
    node = _section(w, table, "sweep")
    for key in node:
        if key not in _SWEEP_KEYS:
            raise w.error(f"unknown key (known: {', '.join(_SWEEP_KEYS)})", "sweep", key)
    samples, seed = node.get("samples", 1), node.get("seed", 0)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise w.error(f"must be a whole number >= 1, got {samples!r}", "sweep", "samples")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise w.error(f"must be a whole number >= 0, got {seed!r}", "sweep", "seed")
    return samples, seed


# -- the runs -----------------------------------------------------------------------------------------------

def draw(kind: str, params: tuple, seed: int, sample: int, name: str):
    """The draw of random axis ``name`` for ``sample`` (module docstring: its own generator)."""
    rng = np.random.default_rng([seed, sample, zlib.crc32(name.encode())])
    if kind == "uniform":
        return float(rng.uniform(*params))
    if kind == "integers":
        return int(rng.integers(*params))
    if kind == "normal":
        return float(rng.normal(*params))
    return params[int(rng.integers(len(params)))]


def expand(sweep: Sweep) -> list[SweepRun]:
    """Every run of ``sweep``, in index order (module docstring)."""
    names = tuple(sweep.grid)
    points = list(itertools.product(*sweep.grid.values())) if names else [()]
    draws = [{n: draw(k, p, sweep.seed, j, n) for n, (k, p) in sweep.random.items()} for j in range(sweep.samples)]
    runs = []
    for i, point in enumerate(points):
        for j in range(sweep.samples):
            runs.append(SweepRun(index=i * sweep.samples + j, point=i, sample=j,
                                 values={**dict(zip(names, point)), **draws[j]}))
    return runs
