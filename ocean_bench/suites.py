"""Suite files (TOML) -> RunSpec[]: a matrix over tasks x algos x variants x grid values x seeds.

A suite file::

    description = "MOPO vs MOPO+OCEAN (paper Table 1)"
    profile = "paper"            # paper | mini | evidence | smoke | ci | test; `--profile` overrides
    seeds = 8                    # an int n (seeds 0..n-1) or a list

    [defaults.rollout]           # settings for every run: [defaults.<section>] or run-level keys
    delta = 0.5

    [[matrix]]                   # one block per experiment; a list is an axis, a scalar is fixed
    task = ["hopper-medium-v2", "walker2d-medium-v2"]
    algo = ["mopo"]
    rollout = ["mbpo", "ocean"]
    "rollout.u_T" = [1.0, "mean"]

    [overrides."walker2d-medium-replay-v2".agent]   # per-task settings
    penalty_coef = 2.5

    [paper_total_steps]          # only under the paper profile: where the paper used other steps
    mopo = 3_000_000

Keys are ``section.field`` of :class:`~ocean_bench.config.RunSpec`'s parts (``data``,
``dynamics``, ``agent``, ``rollout``) or a run-level field; a plugin's parameters are
``rollout.<plugin>.<param>`` / ``agent.<plugin>.<param>`` (or a table ``[defaults.rollout.<plugin>]``),
given to the runs whose strategy / algo is that plugin (see docs/plugins.md); ``task``, ``algo``, ``rollout`` and
``source`` are short for ``data.task``, ``agent.algo``, ``rollout.strategy``, ``data.source``.
What a profile decides (steps, evaluation, data size, dynamics epochs, rollout batch) is not set
in suite files. The same run listed by two blocks runs once.
"""

from __future__ import annotations

import itertools
import re
import tomllib
import typing
from dataclasses import dataclass, fields, replace
from pathlib import Path

import ocean_bench
from ocean_bench import OceanBenchError, plugins
from ocean_bench.config import ALGOS, AgentConfig, DataSpec, DynamicsConfig, RolloutConfig, RunSpec, find_plugin
from ocean_bench.data.tasks import is_minari_id
from ocean_bench.profiles import PROFILES, apply_profile, profile_keys

SECTIONS = {"data": DataSpec, "dynamics": DynamicsConfig, "agent": AgentConfig, "rollout": RolloutConfig}
ALIASES = {"task": "data.task", "algo": "agent.algo", "rollout": "rollout.strategy", "source": "data.source"}
TOP_KEYS = ("description", "profile", "seeds", "paper_total_steps", "defaults", "matrix", "overrides")
#: the most seeds a suite (file or ``--seeds``) may ask for
MAX_SEEDS = 1000
RUN_FIELDS = {f.name: f for f in fields(RunSpec) if f.name not in (*SECTIONS, "seed", "suite", "profile")}


@dataclass(frozen=True)
class Suite:
    name: str
    path: Path
    description: str
    profile: str
    seeds: tuple[int, ...]
    specs: tuple[RunSpec, ...]
    #: runs a reading command could not build (``load_suite(reading=True)``): their plugin cannot be used
    unusable: tuple[UnusableRun, ...] = ()


@dataclass(frozen=True)
class UnusableRun:
    """A run of a suite whose plugin cannot be used (:class:`ocean_bench.plugins.PluginUnusable`). Its run
    id hashes the plugin's parameters with their defaults, so neither the id nor the run's files can be
    named: a reading command shows the run as this, with ``error``, and reads the others."""

    task: str
    algo: str
    rollout: str
    seed: int
    profile: str
    error: str


def suite_dirs() -> list[Path]:
    """Where suite names are looked up: ./suites, then the repository's suites/ folder."""
    repo = Path(ocean_bench.__file__).resolve().parents[1] / "suites"
    return [Path.cwd() / "suites", repo]


#: a suite's name, its file's stem and the folder of its results: word characters, '.' and '-', not
#: starting with '.'
SUITE_NAME = re.compile(r"^\w[\w.-]*$")


def resolve_suite(name_or_path: str) -> tuple[str, Path | None]:
    """What every command that names a suite reads: (its name, which is its results folder
    ``<results>/<name>/``, and its file, None when there is none). A path is an argument that ends in
    ``.toml`` or names a file (never a folder: a results folder ``smoke`` in the current folder does
    not hide the suite ``smoke``); its name is the file's stem. A name is looked up as
    ``<name>.toml`` in :func:`suite_dirs`."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        if not p.exists():
            raise OceanBenchError(f"suite file {p} does not exist")
        name, path = p.stem, p
    else:
        name = name_or_path
        path = next((d / f"{name}.toml" for d in suite_dirs() if (d / f"{name}.toml").is_file()), None)
    if not SUITE_NAME.match(name):
        raise OceanBenchError(f"suite name {name!r} is not allowed: a name from suites/ (word characters, '.' and '-', "
                              "not starting with '.') or a path to a .toml file")
    return name, path


def find_suite(name_or_path: str) -> Path:
    """The file of a suite (:func:`resolve_suite`); an unknown name raises with the known ones."""
    name, path = resolve_suite(name_or_path)
    if path is None:
        known = sorted({f.stem for d in suite_dirs() if d.is_dir() for f in d.glob("*.toml")})
        raise OceanBenchError(f"unknown suite {name_or_path!r}; known suites: {', '.join(known) or 'none'}")
    return path


def _field_types(section: str | None, name: str):
    cls = SECTIONS[section] if section else RunSpec
    hints = typing.get_type_hints(cls)
    return hints[name]


def _type_ok(value, hint) -> bool:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_type_ok(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if origin is tuple:
        (elem, *_) = typing.get_args(hint)
        return isinstance(value, list) and all(_type_ok(v, elem) for v in value)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _is_int(value) -> bool:
    """An int that is not a bool (TOML's ``true`` is no seed or step count)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _admits_int(hint) -> bool:
    return hint is int or int in typing.get_args(hint)


def _type_name(hint) -> str:
    return str(hint).replace("typing.", "").replace("<class '", "").replace("'>", "")


class _Checker:
    """Validates keys and values, with errors naming the file and the key. ``tasks``: each task is
    parsed as a run needs it (a local Minari id must be there); False: only its grammar is checked."""

    def __init__(self, path: Path, tasks: bool = True) -> None:
        self.path = path
        self.tasks = tasks  # False (a reading command): a task's grammar only; an unusable plugin's keys pass

    def fail(self, where: str, msg: str) -> typing.NoReturn:
        raise OceanBenchError(f"suite file {self.path}: {where}: {msg}")

    def plugin_param(self, where: str, section: str, name: str) -> tuple[str, str]:
        """``rollout.<plugin>.<param>``: the plugin must be installed and declare the parameter (its
        type and range are checked when the runs are built)."""
        plugin, param = name.split(".", 1)
        kind = "rollout" if section == "rollout" else "agent"
        if section not in ("rollout", "agent"):
            self.fail(where, f"unknown key {section}.{name!r}; plugin parameters go under rollout.<plugin> "
                             "or agent.<plugin>")
        try:
            p = find_plugin(kind, plugin)
            known = [f.name for f in plugins.param_fields(plugins.load(p))]
        except plugins.PluginUnusable as exc:
            if not self.tasks:  # reading: the runs that use it are shown as unusable
                return section, f"{plugin}.{param}"
            self.fail(where, str(exc))
        except OceanBenchError as exc:
            self.fail(where, str(exc))
        if param not in known:
            self.fail(where, f"unknown parameter {param!r} of {kind} plugin {plugin!r}; allowed: "
                             f"{', '.join(known) or 'none (it has no parameters)'}")
        return section, f"{plugin}.{param}"

    def resolve(self, where: str, key: str) -> tuple[str | None, str]:
        key = ALIASES.get(key, key)
        if key in profile_keys():
            self.fail(where, f"{key!r} is decided by the profile ({', '.join(PROFILES)}), not by suite files")
        if "." in key:
            section, name = key.split(".", 1)
            if section not in SECTIONS:
                self.fail(where, f"unknown section {section!r}; allowed: {', '.join(SECTIONS)}")
            if "." in name:
                return self.plugin_param(where, section, name)
            if name in ("params", "plugin") and section in ("rollout", "agent"):
                self.fail(where, f"{key!r} is set from the installed plugin; give a plugin's parameters as "
                                 f"{section}.<plugin>.<param> or a [defaults.{section}.<plugin>] table")
            allowed = [f.name for f in fields(SECTIONS[section])]
            if name not in allowed:
                self.fail(where, f"unknown key {key!r}; allowed in {section}: {', '.join(allowed)}")
            return section, name
        if key not in RUN_FIELDS:
            allowed = [*ALIASES, *(k for k in RUN_FIELDS if k not in profile_keys())]
            self.fail(where, f"unknown key {key!r}; allowed: {', '.join(allowed)} or section.field")
        return None, key

    def value(self, where: str, section: str | None, name: str, value):
        if "." in name:  # a plugin's parameter: checked against its Params when the run is built
            return value
        hint = _field_types(section, name)
        if not _type_ok(value, hint):
            self.fail(where, f"{value!r} has the wrong type; expected {_type_name(hint)}")
        if isinstance(value, list):
            value = tuple(value)
        if isinstance(value, int) and not isinstance(value, bool) and not _admits_int(hint):
            value = float(value)  # 1 and 1.0 are the same setting (and the same config hash)
        if section == "data" and name == "task":
            from ocean_bench.data.tasks import check_task_id, get_task

            try:
                get_task(value) if self.tasks else check_task_id(value)
            except OceanBenchError as exc:
                self.fail(where, str(exc))
        return value


def _flatten(table: dict, prefix: str = "") -> dict:
    """{"agent": {"penalty_coef": 1}} -> {"agent.penalty_coef": 1}; keys without a section stay."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and ((not prefix and k in SECTIONS) or prefix in ("rollout.", "agent.")):
            out.update(_flatten(v, f"{key}."))  # [rollout.<plugin>]: the plugin's parameters
        else:
            out[key] = v
    return out


def _build(settings: dict[tuple[str | None, str], object], seed: int, suite: str, profile: str,
           paper_steps: dict[str, int]) -> RunSpec:
    parts = {s: {} for s in SECTIONS}
    run = {}
    given: dict[tuple[str, str], dict] = {}  # (section, plugin) -> its parameters
    for (section, name), value in settings.items():
        if "." in name:
            plugin, param = name.split(".", 1)
            given.setdefault((section, plugin), {})[param] = value
        else:
            (parts[section] if section else run)[name] = value
    for section, key in (("rollout", "strategy"), ("agent", "algo")):
        if (section, parts[section].get(key)) in given:
            parts[section]["params"] = tuple(given[(section, parts[section][key])].items())
    if "source" not in parts["data"] and is_minari_id(str(parts["data"].get("task", ""))):
        parts["data"]["source"] = "minari"  # as run single: a Minari id's data come from Minari
    spec = RunSpec(**{s: cls(**parts[s]) for s, cls in SECTIONS.items()}, seed=seed, suite=suite, **run)
    spec = apply_profile(spec, profile)
    if profile == "paper" and spec.agent.algo in paper_steps:
        spec = replace(spec, total_steps=paper_steps[spec.agent.algo])
    return spec


def load_suite(name_or_path: str, profile: str | None = None, seeds: list[int] | None = None,
               reading: bool = False) -> Suite:
    """Parse, validate and expand a suite. Nothing runs; any problem raises one OceanBenchError line.
    ``reading``: the suite's store is only read (status, regress, report), which never needs the data:
    a task's id is checked against the grammar, not looked up under the Minari root."""
    path = find_suite(name_or_path)
    chk = _Checker(path, tasks=not reading)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise OceanBenchError(f"suite file {path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise OceanBenchError(f"suite file {path}: not valid TOML: not UTF-8 text") from None
    except OSError as exc:
        raise OceanBenchError(f"suite file {path}: cannot be read ({exc.strerror or type(exc).__name__})") from None
    for key in raw:
        if key not in TOP_KEYS:
            chk.fail(key, f"unknown top-level key; allowed: {', '.join(TOP_KEYS)}")
    for key in ("description", "profile"):
        if key in raw and not isinstance(raw[key], str):
            chk.fail(key, f"{raw[key]!r} has the wrong type; expected one string"
                     + (f" ({', '.join(PROFILES)})" if key == "profile" else ""))
    profile = profile or raw.get("profile", "paper")
    if profile not in PROFILES:
        chk.fail("profile", f"unknown profile {profile!r}; allowed: {', '.join(PROFILES)}")
    raw_seeds = raw.get("seeds", 1)
    if seeds is None:
        if _is_int(raw_seeds) and 0 < raw_seeds <= MAX_SEEDS:
            seeds = list(range(raw_seeds))
        elif (isinstance(raw_seeds, list) and 0 < len(raw_seeds) <= MAX_SEEDS
              and all(_is_int(s) and s >= 0 for s in raw_seeds)):
            seeds = list(raw_seeds)
        else:
            chk.fail("seeds", f"{raw_seeds!r} is not an int in [1, {MAX_SEEDS}] or a list of at most {MAX_SEEDS} "
                     "ints >= 0")

    def settings_of(where: str, table) -> dict:
        if not isinstance(table, dict):
            chk.fail(where, "must be a table")
        out = {}
        for key, value in _flatten(table).items():
            section, name = chk.resolve(f"{where}.{key}", key)
            out[(section, name)] = chk.value(f"{where}.{key}", section, name, value)
        return out

    paper_steps = raw.get("paper_total_steps", {})
    if not isinstance(paper_steps, dict) or not all(k in ALGOS and _is_int(v) and v > 0
                                                    for k, v in paper_steps.items()):
        chk.fail("paper_total_steps", f"must be a table of algo ({', '.join(ALGOS)}) = positive int, "
                 f"got {paper_steps!r}")
    defaults = settings_of("defaults", raw.get("defaults", {}))
    overrides = raw.get("overrides", {})
    if not isinstance(overrides, dict):
        chk.fail("overrides", "must be a table of task names")
    task_overrides = {}
    for task, table in overrides.items():
        chk.value(f"overrides.{task}", "data", "task", task)
        task_overrides[task] = settings_of(f"overrides.{task}", table)
    blocks = raw.get("matrix", [])
    if not isinstance(blocks, list) or not blocks:
        chk.fail("matrix", "needs at least one [[matrix]] block")

    specs: dict[str, RunSpec] = {}
    unusable: list[UnusableRun] = []
    for i, block in enumerate(blocks):
        where = f"matrix[{i}]"
        if not isinstance(block, dict):
            chk.fail(where, "must be a table")
        block = dict(block)
        if not isinstance(block.pop("name", ""), str):
            chk.fail(f"{where}.name", "has the wrong type; expected one string")
        fixed, axes = {}, {}
        for key, value in _flatten(block).items():
            section, name = chk.resolve(f"{where}.{key}", key)
            hint = _field_types(section, name) if "." not in name else None
            is_axis = isinstance(value, list) and not (typing.get_origin(hint) is tuple and not
                                                       any(isinstance(v, list) for v in value))
            if is_axis:
                if not value:
                    chk.fail(f"{where}.{key}", "an empty list gives no runs")
                axes[(section, name)] = [chk.value(f"{where}.{key}", section, name, v) for v in value]
            else:
                fixed[(section, name)] = chk.value(f"{where}.{key}", section, name, value)
        for combo in itertools.product(*axes.values()):
            settings = {**defaults, **fixed, **dict(zip(axes, combo))}
            task = settings.get(("data", "task"), DataSpec.task)
            settings.update(task_overrides.get(task, {}))
            for seed in seeds:
                try:
                    spec = _build(settings, seed, path.stem, profile, paper_steps)
                except plugins.PluginUnusable as exc:
                    if not reading:
                        chk.fail(where, str(exc))
                    unusable.append(UnusableRun(
                        task=str(task), algo=str(settings.get(("agent", "algo"), AgentConfig.algo)),
                        rollout=str(settings.get(("rollout", "strategy"), RolloutConfig.strategy)), seed=seed,
                        profile=profile, error=str(exc)))
                    continue
                except OceanBenchError as exc:
                    chk.fail(where, str(exc))
                except TypeError as exc:
                    chk.fail(where, f"invalid settings ({exc})")
                prev = specs.setdefault(spec.run_id, spec)
                if prev != spec:  # e.g. a numerics or device axis: settings a run id does not name
                    k = next(f.name for f in fields(spec) if getattr(prev, f.name) != getattr(spec, f.name))
                    chk.fail(where, f"{k} {getattr(prev, k)} and {getattr(spec, k)} give one run id "
                             f"({spec.run_id}): {k} is not part of a run id, so it cannot vary within a suite; set "
                             "one value (in defaults, or with the command's flag)")
    return Suite(name=path.stem, path=path, description=str(raw.get("description", "")), profile=profile,
                 seeds=tuple(seeds), specs=tuple(resolve_sources(list(specs.values()))), unusable=tuple(unusable))


def resolve_sources(specs: list[RunSpec]) -> list[RunSpec]:
    """Replace data source ``auto`` by the source it picks now (once per task), so that a run's id
    says which data it uses: results on built-in data are never mistaken for D4RL runs later."""
    from ocean_bench.data import resolve_auto

    picked: dict[str, str] = {}
    out = []
    for spec in specs:
        if spec.data.source == "auto":
            if spec.data.task not in picked:
                picked[spec.data.task] = resolve_auto(spec.data.task)
            spec = replace(spec, data=replace(spec.data, source=picked[spec.data.task]))
        out.append(spec)
    return out


def _only_conditions(only: list[str]) -> dict[str, set[str]]:
    """``--only`` items -> key (aliases resolved) -> the values any of which it keeps."""
    conds: dict[str, set[str]] = {}
    for item in only:
        if "=" not in item:
            raise OceanBenchError(f"--only expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        conds.setdefault(ALIASES.get(key, key), set()).add(value)
    return conds


def filter_specs(specs, only: list[str]) -> list[RunSpec]:
    """Keep specs matching every ``key=value`` (keys as in suite files, e.g. task=..., algo=...,
    rollout=..., seed=0, rollout.u_T=mean); a key given more than once keeps a spec matching any of
    its values (``task=a task=b``: both tasks). Values compare as strings."""
    conds = _only_conditions(only)

    def get(spec: RunSpec, key: str):
        obj = spec
        for part in key.split("."):
            if not hasattr(obj, part):
                raise OceanBenchError(f"--only: unknown key {key!r}")
            obj = getattr(obj, part)
        return obj

    return [s for s in specs if all(str(get(s, k)) in values for k, values in conds.items())]


def filter_unusable(runs, only: list[str]) -> list[UnusableRun]:
    """:func:`filter_specs` for :class:`UnusableRun`: matched on what they know (task, algo, rollout,
    seed, profile); a key they cannot answer (a setting of the unbuilt run) keeps them, so a problem is
    shown rather than hidden."""
    known = {"data.task": "task", "agent.algo": "algo", "rollout.strategy": "rollout", "seed": "seed",
             "profile": "profile"}
    conds = _only_conditions(only)
    return [r for r in runs if all(k not in known or str(getattr(r, known[k])) in v for k, v in conds.items())]


def parse_seeds(text: str | None) -> list[int] | None:
    """``"3"`` -> [0, 1, 2]; ``"0,4,5"`` -> [0, 4, 5]; None -> None."""
    if text is None:
        return None
    try:
        if "," in text:
            seeds = [int(t) for t in text.split(",") if t.strip()]
            if not seeds:
                raise ValueError
            if min(seeds) < 0:
                raise OceanBenchError(f"--seeds: each seed must be >= 0, got {text!r}")
            if len(seeds) > MAX_SEEDS:
                raise OceanBenchError(f"--seeds: at most {MAX_SEEDS} seeds, got {len(seeds)}")
            return seeds
        n = int(text)
    except ValueError:
        raise OceanBenchError(f"--seeds expects N or a comma list, got {text!r}") from None
    if not 1 <= n <= MAX_SEEDS:
        raise OceanBenchError(f"--seeds must be >= 1 and <= {MAX_SEEDS}, got {n}")
    return list(range(n))
