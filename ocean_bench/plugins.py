"""Rollout strategies and base algorithms from other packages, declared as entry points.

A package declares them in its ``pyproject.toml``::

    [project.entry-points."ocean_bench.rollouts"]
    cautious = "mypkg.cautious:CautiousRollout"

    [project.entry-points."ocean_bench.agents"]
    mopo_std = "mypkg.std_penalty:StdPenaltyMOPO"

A rollout plugin is a subclass of ``ocean_bench.rollout.base.RolloutStrategy``; an agent plugin a
subclass of ``ocean_bench.agents.sac.SAC`` with ``like``, the built-in model-based algorithm whose
loop, dynamics and per-task settings it takes. Either may declare ``Params``, a dataclass of its own
parameters (defaults required; ``field(metadata={"range": "(0, 1]"})`` or ``{"choices": (...)}``
bound a value as :data:`ocean_bench.config.RANGES` does). Entry points are read with
``importlib.metadata``; a plugin is imported only when a run, a listing or a check needs it, and one
that fails to import, or is of the wrong kind, fails only what uses it, with its error in one line.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.metadata as md
import inspect
import re
import sys
import types
import typing
from dataclasses import dataclass
from functools import cache

from ocean_bench import OceanBenchError

#: kind -> entry-point group
GROUPS = {"rollout": "ocean_bench.rollouts", "agent": "ocean_bench.agents"}
#: kind -> (module, class) every plugin of that kind must subclass (checked on its MRO by name: the
#: plugin's module imports the base itself, this module does not)
BASES = {"rollout": ("ocean_bench.rollout.base", "RolloutStrategy"), "agent": ("ocean_bench.agents.sac", "SAC")}


class PluginUnusable(OceanBenchError):
    """A declared plugin that cannot be used: it fails to import, is of the wrong kind, or its class
    breaks a rule (``Params``, an agent's ``like``). Commands that only read a store (status, regress)
    show the runs that use it as such and go on with the others."""


@dataclass(frozen=True)
class Plugin:
    """One entry point: ``name`` in ``kind``'s group, from distribution ``dist`` at ``version``;
    ``value`` is its ``module:attr``."""

    name: str
    kind: str
    dist: str
    version: str
    value: str

    @property
    def identity(self) -> str:
        """``dist version``: what a run id hashes beside the name and the parameters."""
        return f"{self.dist} {self.version}"


#: a plugin's name: what a run id and its file names hold (the grammar of a task id, without a version)
NAME = re.compile(r"^\w+(?:-\w+)*$", re.ASCII)


@cache
def declared(kind: str) -> tuple[Plugin, ...]:
    """Every entry point of ``kind``'s group in this environment (nothing is imported)."""
    out = []
    for ep in md.entry_points(group=GROUPS[kind]):
        dist = getattr(ep, "dist", None)
        out.append(Plugin(ep.name, kind, dist.metadata["Name"] if dist else "?", dist.version if dist else "?",
                          ep.value))
    return tuple(sorted(out, key=lambda p: (p.name, p.dist)))


def find(kind: str, name: str, builtins: tuple[str, ...]) -> Plugin | None:
    """The plugin ``name`` of ``kind``, None when no package declares it; one-line error when two
    distributions declare it or it is named like a built-in (``builtins``)."""
    same = [p for p in declared(kind) if p.name == name]
    if name in builtins:
        if same:
            raise OceanBenchError(f"{kind} plugin {name!r} of {same[0].identity} is named like the built-in "
                                  f"{kind} {name!r} of ocean-bench: the built-in is used; rename its entry "
                                  f"point in group {GROUPS[kind]}")
        return None
    if len(same) > 1:
        raise OceanBenchError(f"{kind} plugin {name!r} is declared by two distributions ("
                              + " and ".join(f"{p.identity}: {p.value}" for p in same)
                              + "); uninstall one")
    if same and not NAME.match(name):  # it names files (a run id) and columns: no path, no spaces
        raise OceanBenchError(f"{kind} plugin {name!r} of {same[0].identity} has a name ocean-bench cannot use: "
                              "a plugin name is letters, digits and _ in words joined by - (as a task id); "
                              f"rename its entry point in group {GROUPS[kind]}")
    return same[0] if same else None


def is_subclass_by_name(cls, base: tuple[str, str]) -> bool:
    return isinstance(cls, type) and any((c.__module__, c.__qualname__) == base for c in cls.__mro__)


@cache
def load(plugin: Plugin):
    """The plugin's class, imported and checked (a subclass of its kind's base; an agent's ``like`` one
    of ``model_based``; ``Params`` a dataclass with defaults); one-line error naming it otherwise."""
    what = f"{plugin.kind} plugin {plugin.name!r} ({plugin.identity}, {plugin.value})"
    try:
        module, _, attr = plugin.value.partition(":")
        obj = importlib.import_module(module)
        for part in attr.split(".") if attr else ():
            obj = getattr(obj, part)
    except (Exception, SystemExit) as exc:  # any import-time failure of foreign code is that plugin's alone
        raise PluginUnusable(f"{what} failed to import: {type(exc).__name__}: {exc}") from None
    base = BASES[plugin.kind]
    if not is_subclass_by_name(obj, base):
        raise PluginUnusable(f"{what} is not a subclass of {base[0]}.{base[1]}")
    params = getattr(obj, "Params", None)
    if params is not None and not (dataclasses.is_dataclass(params) and isinstance(params, type)):
        raise PluginUnusable(f"{what}: its Params must be a dataclass")
    for f in dataclasses.fields(params) if params is not None else ():
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise PluginUnusable(f"{what}: parameter {f.name!r} needs a default")
    return obj


def param_fields(cls) -> tuple[dataclasses.Field, ...]:
    params = getattr(cls, "Params", None)
    return dataclasses.fields(params) if params is not None else ()


def param_defaults(cls) -> dict:
    """name -> default of each of the plugin's parameters."""
    return {f.name: (f.default if f.default is not dataclasses.MISSING else f.default_factory())
            for f in param_fields(cls)}


def param_hints(cls) -> dict:
    params = cls.Params
    return typing.get_type_hints(params, vars(sys.modules.get(params.__module__, object())))


def _type_ok(value, hint) -> bool:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint in (bool, str):
        return isinstance(value, hint)
    return False


def _type_name(hint) -> str:
    return str(hint).replace("typing.", "").replace("<class '", "").replace("'>", "")


def parse_value(text: str, hint):
    """A CLI ``key=value`` string as the parameter's type (int, float, bool, str, or None for "none")."""
    options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) \
        else (hint,)
    if type(None) in options and text.lower() == "none":
        return None
    for h in options:
        if h is bool and text.lower() in ("true", "false"):
            return text.lower() == "true"
        if h is int:
            try:
                return int(text)
            except ValueError:
                pass
        if h is float:
            try:
                return float(text)
            except ValueError:
                pass
    return text


def resolve_params(plugin: Plugin, given: dict, where: str, check_range) -> tuple:
    """``given`` (name -> value) checked against the plugin's ``Params`` -> every parameter, defaults
    filled in, as sorted ``(name, value)`` pairs (what the run id hashes). ``check_range(name, value,
    rule)`` is :func:`ocean_bench.config.check_range`. One-line errors name ``where`` and the key."""
    cls = load(plugin)
    fields = {f.name: f for f in param_fields(cls)}
    for key in given:
        if key not in fields:
            raise OceanBenchError(f"{where}: unknown parameter {key!r} of {plugin.kind} plugin {plugin.name!r}; "
                                  f"allowed: {', '.join(fields) or 'none (it has no parameters)'}")
    hints = param_hints(cls) if fields else {}
    out = param_defaults(cls)
    for key, value in given.items():
        if not _type_ok(value, hints[key]):
            raise OceanBenchError(f"{where}.{key}: {value!r} has the wrong type; expected {_type_name(hints[key])}")
        if isinstance(value, int) and not isinstance(value, bool) and not (
                hints[key] is int or int in typing.get_args(hints[key])):
            value = float(value)  # 1 and 1.0 are one setting (and one run id) where ints are not allowed
        out[key] = value
    for key, value in out.items():
        meta = fields[key].metadata
        if "range" in meta:
            check_range(f"{where}.{key}", value, meta["range"])
        if "choices" in meta and value not in meta["choices"]:
            raise OceanBenchError(f"{where}.{key} must be one of {', '.join(map(str, meta['choices']))}, "
                                  f"got {value!r}")
    return tuple(sorted(out.items()))


def make_params(cls, params: tuple):
    """The plugin's ``Params`` instance for a run's resolved ``params`` pairs (None: it declares none)."""
    p = getattr(cls, "Params", None)
    return None if p is None else p(**dict(params))


def source_digest(cls) -> str:
    """sha256 (16 hex) of the source of the module that defines ``cls``: the manifest records it, so a
    resume under other plugin code (an edited editable install, another build of one version) warns."""
    try:
        text = inspect.getsource(sys.modules[cls.__module__])
    except (OSError, TypeError, KeyError):
        return "unknown"
    return hashlib.sha256(text.encode()).hexdigest()[:16]
