"""Frozen run configuration. ``RunSpec.run_id`` is a stable hash of everything that changes results."""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from ocean_bench import OceanBenchError, plugins

#: the model-based algorithms (dynamics ensemble, rollouts) and the model-free baselines of Table 1
#: (trained by the same loop on the dataset alone: no ensemble, no rollouts, all-real batches)
MODEL_BASED = ("mopo", "combo", "rambo")
MODEL_FREE = ("cql", "td3bc", "iql")
ALGOS = (*MODEL_BASED, *MODEL_FREE)
#: per-algorithm defaults of the model-based loop (OfflineRL-Kit's), used where AgentConfig says None
ALGO_DEFAULTS: dict[str, dict] = {
    # actor_lr_schedule: OfflineRL-Kit's run_mopo.py / run_combo.py anneal the actor's lr with
    # CosineAnnealingLR over the run's epochs (stepped every 1000 gradient steps); run_rambo.py does not.
    # alpha_clamp: its SACPolicy (MOPO's and RAMBO's) clamps alpha to [0, 1]; its CQL/COMBO policy does not.
    # model_retain_rollouts: its fake buffer keeps 5 epochs of refills: 5 for MOPO and COMBO (one
    # refill per 1000 steps), 20 for RAMBO (4 refills per 1000 steps x 5).
    # update_order: its SACPolicy (MOPO, RAMBO) updates critics, actor, alpha; its COMBO policy actor,
    # alpha, critics.
    # alpha_lr, target_entropy: run_rambo.py uses alpha lr 3e-4 and a fixed target entropy of -3
    # (None: -|A|); run_mopo.py and run_combo.py 1e-4 and -|A|.
    "mopo": {"real_ratio": 0.05, "rollout_freq": 1000, "actor_lr_schedule": "cosine", "alpha_clamp": True,
             "model_retain_rollouts": 5, "alpha_lr": 1e-4, "target_entropy": None,
             "update_order": "critic_first", "squash_eps": 1e-6},
    "combo": {"real_ratio": 0.5, "rollout_freq": 1000, "actor_lr_schedule": "cosine", "alpha_clamp": False,
              "model_retain_rollouts": 5, "alpha_lr": 1e-4, "target_entropy": None,
              "update_order": "actor_first", "squash_eps": 1e-6},
    "rambo": {"real_ratio": 0.5, "rollout_freq": 250, "actor_lr_schedule": "constant", "alpha_clamp": True,
              "model_retain_rollouts": 20, "alpha_lr": 3e-4, "target_entropy": -3.0,
              "update_order": "critic_first", "squash_eps": 1e-6},
    # the model-free baselines (reference/SOURCES.md): every batch is real. CQL is SAC as OfflineRL-Kit's
    # CQLPolicy (actor, alpha, critics; alpha unclamped, alpha lr 1e-4, no lr schedule: run_cql.py);
    # TD3+BC and IQL use none of SAC's settings.
    "cql": {"real_ratio": 1.0, "actor_lr_schedule": "constant", "alpha_clamp": False, "alpha_lr": 1e-4,
            "target_entropy": None, "update_order": "actor_first", "squash_eps": 1e-6},
    "td3bc": {"real_ratio": 1.0},
    "iql": {"real_ratio": 1.0},
}
#: CQL's weight of the conservative term: OfflineRL-Kit's run_cql.py ("cql-weight=5.0 ... for all
#: D4RL-Gym tasks"), used where ``AgentConfig.cql_weight`` is None
CQL_WEIGHT = 5.0
#: AgentConfig fields of the model-based loop: a model-free run refuses them (see
#: :func:`model_options`), and profiles leave them out of its spec
MODEL_AGENT_FIELDS = ("penalty_coef", "rollout_length", "rollout_freq", "rollout_batch_size",
                      "model_retain_rollouts", "adv_weight", "adv_update_freq", "adv_steps", "adv_batch_size",
                      "adv_rollout_length", "adv_lr", "bc_epochs", "bc_objective", "bc_batch_size", "bc_lr")
#: plain SAC outside the model-based loop (the online behaviour-policy training): no schedule, no clamp
SAC_DEFAULTS: dict = {"actor_lr_schedule": "constant", "alpha_clamp": False, "model_retain_rollouts": 5,
                      "alpha_lr": 1e-4, "target_entropy": None, "update_order": "actor_first",
                      "squash_eps": 0.0}
#: AgentConfig fields whose None means "the algorithm's default"
AGENT_RESOLVED = ("real_ratio", "rollout_freq", "actor_lr_schedule", "alpha_clamp", "model_retain_rollouts",
                  "alpha_lr", "target_entropy", "update_order", "squash_eps")
#: per-algorithm dynamics training (OfflineRL-Kit): run_rambo.py trains its own model with lr 3e-4,
#: holdout ratio 0.1, log-variance bound coefficient 0.001 and patience 10, on observations it has
#: normalised (so the model's targets s' - s are in units of the observations' std); MOPO and COMBO share the
#: defaults below. Used where DynamicsConfig says None (see :func:`resolve_dynamics`).
ALGO_DYNAMICS_DEFAULTS: dict[str, dict] = {
    "mopo": {"lr": 1e-3, "holdout_ratio": 0.2, "logvar_loss_coef": 0.01, "patience": 5, "target_scale": "none"},
    "combo": {"lr": 1e-3, "holdout_ratio": 0.2, "logvar_loss_coef": 0.01, "patience": 5, "target_scale": "none"},
    "rambo": {"lr": 3e-4, "holdout_ratio": 0.1, "logvar_loss_coef": 0.001, "patience": 10,
              "target_scale": "obs_std"},
}
LR_SCHEDULES = ("cosine", "constant")
#: which members and output dimensions the uncertainty estimators see (see dynamics/uncertainty.py)
UNCERTAINTY_SCOPES = ("all", "elites")
#: the action OCEAN's exploration noise (and the noise ablation's) is added to
NOISE_CENTRES = ("sample", "mean")
ROLLOUTS = ("mbpo", "ocean", "noise", "truncation")
SELECTIONS = ("min", "median", "random")
PRECISIONS = ("fp32", "bf16")
#: COMBO's states where Q is pushed down (AgentConfig.cql_rho)
CQL_RHOS = ("mix", "model")
#: options added after run ids were first published, with the value that reproduces the runs made
#: before they existed: at that value they stay out of the hashes, so old run ids and cached
#: models stay valid. ``section.field`` -> value.
HASHED_IF_CHANGED = {"dynamics.precision": "fp32", "agent.precision": "fp32",
                     "agent.cql_hidden": (256, 256, 256), "agent.td3bc_alpha": 2.5, "agent.td3bc_actor_lr": 3e-4,
                     "agent.policy_noise": 0.2, "agent.noise_clip": 0.5, "agent.policy_freq": 2,
                     "agent.td3bc_normalize_states": True, "agent.iql_expectile": 0.7, "agent.iql_beta": 3.0,
                     "agent.iql_adv_max": 100.0, "agent.iql_actor_lr": 3e-4, "agent.iql_value_lr": 3e-4,
                     "agent.iql_reward_scaling": True, "rollout.params": (), "rollout.plugin": "",
                     "agent.params": (), "agent.plugin": "", "rollout.figure_horizon": None,
                     "rollout.figure_states": 200}


def check_precision(what: str, value: str) -> None:
    """One-line error unless ``value`` is one of :data:`PRECISIONS`; ``what`` names the option."""
    if value not in PRECISIONS:
        raise OceanBenchError(f"{what} must be {' or '.join(PRECISIONS)}, got {value!r}")


def check_choice(what: str, value, allowed: tuple, none_ok: bool = False) -> None:
    """One-line error unless ``value`` is one of ``allowed`` (or None when ``none_ok``)."""
    if not (value in allowed or (none_ok and value is None)):
        raise OceanBenchError(f"{what} must be one of {', '.join(allowed)}, got {value!r}")


#: the allowed range of every numeric option, ``section.field`` (run-level: ``field``) -> ">= a", "> a" or
#: an interval "[a, b]" / "(a, b)" / "(a, b]" / "[a, b)". None (the default) is always allowed; a tuple
#: is checked element by element; a word (delta "random", u_T "mean") is checked by its section.
RANGES = {
    # sizes that allocate have an upper bound, named in the error: data.size 5x the largest D4RL set (2M),
    # rollout.n 100x the paper's 10 (a rollout step holds B x (n + 1) rows), network widths 16x the paper's 256
    "data.size": "[1, 10000000]", "data.seed": ">= 0",
    "dynamics.num_members": ">= 1", "dynamics.num_elites": ">= 1", "dynamics.hidden": "[1, 4096]",
    "dynamics.weight_decay": ">= 0", "dynamics.lr": "> 0", "dynamics.batch_size": ">= 1",
    "dynamics.holdout_ratio": "(0, 1)", "dynamics.max_holdout": ">= 1", "dynamics.patience": ">= 1",
    "dynamics.max_epochs": ">= 1", "dynamics.logvar_loss_coef": ">= 0",
    "agent.actor_lr": "> 0", "agent.critic_lr": "> 0", "agent.alpha_lr": "> 0", "agent.gamma": "[0, 1]",
    "agent.tau": "(0, 1]", "agent.batch_size": ">= 1", "agent.hidden": "[1, 4096]", "agent.penalty_coef": ">= 0",
    "agent.rollout_length": ">= 1", "agent.rollout_freq": ">= 1", "agent.rollout_batch_size": ">= 1",
    "agent.model_retain_rollouts": ">= 1", "agent.real_ratio": "[0, 1]", "agent.cql_weight": ">= 0",
    "agent.cql_temperature": "> 0", "agent.num_repeat_actions": ">= 1", "agent.combo_critic_hidden": "[1, 4096]",
    "agent.cql_alpha_lr": "> 0", "agent.adv_weight": ">= 0", "agent.adv_update_freq": ">= 0",
    "agent.adv_steps": ">= 1", "agent.adv_batch_size": ">= 1", "agent.adv_rollout_length": ">= 1",
    "agent.adv_lr": "> 0", "agent.bc_epochs": ">= 0", "agent.bc_batch_size": ">= 1", "agent.bc_lr": "> 0",
    "agent.squash_eps": ">= 0", "agent.combo_actor_hidden": "[1, 4096]", "agent.policy_freq": ">= 1",
    "agent.iql_expectile": "(0, 1)",
    "rollout.n": "[1, 1000]", "rollout.delta": "> 0", "rollout.u_T": ">= 0", "rollout.lam": "> 0",
    # Figure 1's rollouts after training: N start states x H steps x 3 policies rows are kept
    "rollout.figure_horizon": "[1, 1000]", "rollout.figure_states": "[1, 10000]",
    "seed": ">= 0", "total_steps": ">= 1", "eval_every": ">= 1", "eval_episodes": ">= 1",
    "final_eval_episodes": ">= 1", "checkpoint_every": ">= 1", "tail_evals": ">= 1", "tail_eval_every": ">= 1",
}


def in_range(value: float, rule: str) -> bool:
    """Whether ``value`` is finite and satisfies ``rule`` (a :data:`RANGES` value)."""
    if not math.isfinite(value):
        return False
    if rule[0] in "[(":
        lo, hi = (float(x) for x in rule[1:-1].split(","))
        return (lo <= value if rule[0] == "[" else lo < value) and (value <= hi if rule[-1] == "]" else value < hi)
    op, bound = rule.split()
    return value >= float(bound) if op == ">=" else value > float(bound)


def check_range(name: str, value, rule: str) -> None:
    """One-line error naming the option, the value and the allowed range unless ``value`` is in it."""
    values = value if isinstance(value, tuple) else (value,)
    if not values:
        raise OceanBenchError(f"{name} needs at least one value, got ()")
    for v in values:
        if isinstance(v, int | float) and not isinstance(v, bool) and not in_range(v, rule):
            what = (f"must be {rule}" if rule[0] not in "[(" else f"must be in {rule}") + (
                " (each value)" if values is value else "")
            raise OceanBenchError(f"{name} {what}, got {value!r}")


def check_ranges(section: str | None, obj) -> None:
    """:func:`check_range` for every field of config section ``obj`` that :data:`RANGES` lists."""
    prefix = f"{section}." if section else ""
    for key, rule in RANGES.items():
        if key.startswith(prefix) and (section or "." not in key):
            check_range(key, getattr(obj, key[len(prefix):]), rule)


_DEVICES_HERE = contextvars.ContextVar("devices_here", default=True)


@contextlib.contextmanager
def devices_elsewhere():
    """Within the block, :func:`check_device` checks a device's name only: the runs train on other
    machines (Ray's workers, whose GPUs the driver may lack), which check it themselves."""
    token = _DEVICES_HERE.set(False)
    try:
        yield
    finally:
        _DEVICES_HERE.reset(token)


def check_device(device: str) -> None:
    """One-line error unless torch can run on ``device`` here: "cpu", or "cuda" / "cuda:N" with that GPU
    visible (within :func:`devices_elsewhere`: a valid name)."""
    if device == "cpu":
        return
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        dev = None
    if dev is None or dev.type not in ("cpu", "cuda"):
        raise OceanBenchError(f"unknown device {device!r}; valid: cpu, cuda, cuda:N")
    if not _DEVICES_HERE.get():
        return
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise OceanBenchError(f"device {device!r}: no CUDA GPU is visible to torch here; use --device cpu")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise OceanBenchError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")


def find_plugin(kind: str, name: str) -> plugins.Plugin:
    """The installed plugin ``name`` of ``kind`` ("rollout" or "agent"); one-line error naming the
    built-ins and the installed plugins when there is none (see :mod:`ocean_bench.plugins`)."""
    builtins = ROLLOUTS if kind == "rollout" else ALGOS
    plugin = plugins.find(kind, name, builtins)
    if plugin is None:
        what = "rollout" if kind == "rollout" else "algo"
        extra = sorted({p.name for p in plugins.declared(kind)} - set(builtins))
        raise OceanBenchError(f"unknown {what} {name!r}; valid: {', '.join(builtins)}"
                              + (f"; installed plugins: {', '.join(extra)}" if extra else ""))
    return plugin


def resolve_plugin(cfg, kind: str, name: str) -> None:
    """Set ``cfg.params`` (the plugin's parameters, checked, defaults filled in) and ``cfg.plugin`` (its
    distribution and version) of a frozen config section whose strategy / algo is plugin ``name``."""
    plugin = find_plugin(kind, name)
    params = plugins.resolve_params(plugin, dict(cfg.params), f"{kind}.{name}", check_range)
    if kind == "agent":
        check_like(plugin)
    object.__setattr__(cfg, "params", params)
    object.__setattr__(cfg, "plugin", plugin.identity)


def check_like(plugin: plugins.Plugin) -> None:
    """One-line error unless agent plugin ``plugin``'s class names in ``like`` a built-in model-based algo
    and in ``penalty_estimator`` a built-in estimator (a plugin cannot add one)."""
    from ocean_bench.dynamics.uncertainty import ESTIMATORS

    cls = plugins.load(plugin)
    if (like := getattr(cls, "like", None)) not in MODEL_BASED:
        raise plugins.PluginUnusable(f"agent plugin {plugin.name!r} ({plugin.identity}): its class attribute "
                                     f"`like` must name the built-in algorithm whose loop and settings it takes "
                                     f"({', '.join(MODEL_BASED)}), got {like!r}")
    if (est := getattr(cls, "penalty_estimator", None)) not in ESTIMATORS:
        raise plugins.PluginUnusable(f"agent plugin {plugin.name!r} ({plugin.identity}): penalty_estimator "
                                     f"{est!r} is none of {', '.join(ESTIMATORS)} (a plugin cannot add an "
                                     "uncertainty estimator)")


def refuse_params(cfg, kind: str, name: str) -> None:
    """One-line error when a built-in strategy / algo ``name`` is given plugin parameters."""
    if cfg.params or cfg.plugin:
        raise OceanBenchError(f"{kind} {name!r} is built in: it takes no plugin parameters, got "
                              f"{dict(cfg.params) or cfg.plugin!r}")


def variant_name(kind: str, name: str, params: tuple) -> str:
    """``name``, followed by the plugin parameters in ``params`` that differ from the plugin's defaults."""
    if not params:
        return name
    defaults = plugins.param_defaults(plugins.load(find_plugin(kind, name)))
    return " ".join([name, *(f"{k}={v}" for k, v in params if defaults.get(k, object()) != v)])


def base_algo(algo: str) -> str:
    """The built-in algorithm whose loop defaults, dynamics and per-task settings ``algo`` takes:
    itself, or an agent plugin's ``like``."""
    if algo in ALGOS or algo in ("sac",):
        return algo
    return plugins.load(find_plugin("agent", algo)).like


def drop_unchanged(section: str, d: dict) -> dict:
    """``d`` (asdict of one config section) without the :data:`HASHED_IF_CHANGED` fields at their value."""
    return {k: v for k, v in d.items() if HASHED_IF_CHANGED.get(f"{section}.{k}", object()) != v}


@dataclass(frozen=True)
class DataSpec:
    task: str = "hopper-random-v2"
    source: str = "builtin"
    #: transitions of the built-in dataset (None: the full default size)
    size: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        from ocean_bench.data.tasks import SOURCES, check_task_id, is_minari_id

        check_task_id(self.task)
        if self.source not in SOURCES:
            raise OceanBenchError(f"unknown data source {self.source!r}; valid: {', '.join(SOURCES)}")
        if is_minari_id(self.task) and self.source not in ("minari", "auto"):
            raise OceanBenchError(f"task {self.task} is a Minari dataset id: its data source must be minari "
                                  f"(or auto), got {self.source!r}")
        check_ranges("data", self)


@dataclass(frozen=True)
class DynamicsConfig:
    """OfflineRL-Kit's defaults."""

    num_members: int = 7
    num_elites: int = 5
    hidden: tuple[int, ...] = (200, 200, 200, 200)
    weight_decay: tuple[float, ...] = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
    #: None: the algorithm's default (``ALGO_DYNAMICS_DEFAULTS``) for lr, holdout_ratio, patience, logvar_loss_coef
    lr: float | None = None
    batch_size: int = 256
    holdout_ratio: float | None = None
    max_holdout: int = 1000
    patience: int | None = None
    #: stop after this many epochs even without convergence (None: no limit)
    max_epochs: int | None = None
    logvar_loss_coef: float | None = None
    #: each member trains on its own bootstrap resample (with replacement) of the training set, drawn
    #: once and reshuffled every epoch, as OfflineRL-Kit; False: every member sees the whole set
    bootstrap: bool = True
    #: units of the next-state targets: "none" (raw) or "obs_std" (divided by the dataset's observation
    #: std + 1e-3, as OfflineRL-Kit's RAMBO trains on normalised observations: the log-variance bounds,
    #: holdout MSE and the uncertainty estimators then work in those units); None: the algorithm's default
    target_scale: str | None = None
    #: initial weights: "trunc_normal" (std 1 / (2 sqrt(fan_in)), zero bias: OfflineRL-Kit's) or
    #: "uniform" (+-1 / sqrt(fan_in) for weights and bias, as nn.Linear)
    init: str = "trunc_normal"
    #: one model per task shared by all seeds and variants (the paper's protocol)
    share_across_seeds: bool = True
    #: matmuls of training in fp32, or in bf16 (opt-in, faster: autocast; loss, gradients'
    #: accumulation and Adam stay fp32). Rollouts have their own ``rollout.model_precision``.
    precision: str = "fp32"

    def __post_init__(self) -> None:
        check_precision("dynamics precision", self.precision)
        check_choice("target_scale", self.target_scale, ("none", "obs_std"), none_ok=True)
        check_choice("dynamics init", self.init, ("trunc_normal", "uniform"))
        check_ranges("dynamics", self)
        if self.num_elites > self.num_members:
            raise OceanBenchError(f"dynamics.num_elites ({self.num_elites}) must be <= dynamics.num_members "
                                  f"({self.num_members})")
        if len(self.weight_decay) != len(self.hidden) + 1:
            raise OceanBenchError(f"dynamics.weight_decay has {len(self.weight_decay)} values; it needs one per layer "
                                  f"(len(dynamics.hidden) + 1 = {len(self.hidden) + 1})")


@dataclass(frozen=True)
class AgentConfig:
    """SAC settings and the model-based loop (OfflineRL-Kit's MOPO defaults).
    ``None`` means the per-task value from ``offlinerl_kit_hparams.csv``."""

    algo: str = "mopo"
    actor_lr: float = 1e-4
    #: SAC's order within a step: "critic_first" (critics, actor, alpha) or "actor_first" (actor,
    #: alpha, critics); None: the algorithm's default (OfflineRL-Kit's: critic_first for MOPO and
    #: RAMBO, actor_first for COMBO; plain SAC, which trained the shipped behaviour policies: actor_first)
    update_order: str | None = None
    #: "cosine" (annealed to 0 over the run, stepped every 1000 gradient steps) or "constant";
    #: None: the algorithm's default (``ALGO_DEFAULTS``: cosine for MOPO and COMBO, constant for RAMBO)
    actor_lr_schedule: str | None = None
    critic_lr: float = 3e-4
    #: the tanh correction of the actor's log-density: log(1 - a^2 + squash_eps); 0: the exact form;
    #: None: the algorithm's default (OfflineRL-Kit's 1e-6; plain SAC: exact)
    squash_eps: float | None = None
    #: None: the algorithm's default (``ALGO_DEFAULTS``)
    alpha_lr: float | None = None
    #: clamp alpha = exp(log alpha) to [0, 1] where it is used; None: the algorithm's default
    alpha_clamp: bool | None = None
    #: SAC's entropy target; None: the algorithm's default (-|A|, or RAMBO's -3)
    target_entropy: float | None = None
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    hidden: tuple[int, ...] = (256, 256)
    penalty_coef: float | None = None
    rollout_length: int | None = None
    #: None: the algorithm's default (``ALGO_DEFAULTS``)
    rollout_freq: int | None = None
    rollout_batch_size: int = 50_000
    #: refills the model buffer keeps (None: the algorithm's default, ``ALGO_DEFAULTS``)
    model_retain_rollouts: int | None = None
    #: None: the algorithm's default (``ALGO_DEFAULTS``)
    real_ratio: float | None = None

    # COMBO (OfflineRL-Kit's run_combo.py defaults)
    #: beta, weight of the conservative term (None: per-task ``combo_cql_weight``)
    cql_weight: float | None = None
    #: T of the soft maximum T * logsumexp(Q / T)
    cql_temperature: float = 1.0
    #: R: actions drawn per state from each proposal (pi(.|s), pi(.|s'), uniform)
    num_repeat_actions: int = 10
    #: states where Q is pushed down: "mix" (every row of the batch) or "model" (model rows only)
    cql_rho: str = "mix"
    #: Bellman target without the entropy term
    cql_deterministic_backup: bool = True
    combo_critic_hidden: tuple[int, ...] = (256, 256, 256)
    #: COMBO's actor (OfflineRL-Kit's run_combo.py: the same [256, 256, 256]); None: ``hidden``
    combo_actor_hidden: tuple[int, ...] | None = (256, 256, 256)
    #: the soft maximum's grouping: "per_repeat" (logsumexp over the 3 proposals of each (state,
    #: repeat), mean over repeats: OfflineRL-Kit's code) or "all" (over all 3R samples: CQL's code)
    cql_logsumexp: str = "per_repeat"
    #: CQL-Lagrange: tune the weight's multiplier so that beta * gap approaches ``cql_target_gap``
    cql_lagrange: bool = False
    cql_target_gap: float = 10.0
    cql_alpha_lr: float = 3e-4

    # RAMBO (OfflineRL-Kit's run_rambo.py defaults)
    #: weight of the adversarial term (None: per-task ``rambo_adv_weight``)
    adv_weight: float | None = None
    #: policy steps between adversarial model updates (0: never)
    adv_update_freq: int = 1000
    #: model gradient steps per adversarial update
    adv_steps: int = 1000
    adv_batch_size: int = 256
    #: steps of each adversarial rollout before restarting from dataset states (None: the rollout length)
    adv_rollout_length: int | None = None
    adv_lr: float = 3e-4
    #: epochs of behaviour cloning before training
    bc_epochs: int = 50
    #: "mse": squared error of a sampled action to the dataset action (OfflineRL-Kit's RAMBO);
    #: "nll": -log pi(a|s) of the dataset action
    bc_objective: str = "mse"
    bc_batch_size: int = 256
    bc_lr: float = 1e-4
    #: the hidden layers of the actor and the critics in fp32, or in bf16 (opt-in, faster on CPUs
    #: with AMX at one thread: autocast; output layers, losses and Adam stay fp32)
    precision: str = "fp32"

    # CQL (OfflineRL-Kit's run_cql.py): the COMBO settings above (cql_weight None: CQL_WEIGHT, R,
    # T, cql_logsumexp, cql_lagrange, ...) on all-real batches, actor and critics of cql_hidden
    cql_hidden: tuple[int, ...] = (256, 256, 256)

    # TD3+BC (Fujimoto & Gu 2021; OfflineRL-Kit's run_td3bc.py): actor and critics of ``hidden``
    #: alpha of lambda = alpha / mean|Q(s, pi(s))|
    td3bc_alpha: float = 2.5
    td3bc_actor_lr: float = 3e-4
    #: target policy smoothing: noise N(0, policy_noise^2) clipped to +-noise_clip
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    #: actor and target updates every policy_freq critic steps
    policy_freq: int = 2
    #: states normalised by the dataset's mean and std (+ 1e-3)
    td3bc_normalize_states: bool = True

    # IQL (Kostrikov et al. 2022; OfflineRL-Kit's run_iql.py): actor, critics and value of ``hidden``
    #: tau of the expectile loss of V
    iql_expectile: float = 0.7
    #: beta, the inverse temperature of the advantage weights exp(beta * (Q - V))
    iql_beta: float = 3.0
    #: the advantage weights are clipped to at most this
    iql_adv_max: float = 100.0
    iql_actor_lr: float = 3e-4
    iql_value_lr: float = 3e-4
    #: rewards scaled by 1000 / (max - min episode return of the dataset), as IQL for locomotion
    iql_reward_scaling: bool = True

    #: an agent plugin's parameters, ``(name, value)`` pairs sorted by name with its defaults filled in,
    #: and its distribution and version (set from the installed plugin; empty for a built-in algo)
    params: tuple[tuple[str, Any], ...] = ()
    plugin: str = ""

    def __post_init__(self) -> None:
        if self.algo in ALGOS or self.algo == "sac":
            refuse_params(self, "algo", self.algo)
        else:
            resolve_plugin(self, "agent", self.algo)
        check_precision("agent precision", self.precision)
        check_choice("actor_lr_schedule", self.actor_lr_schedule, LR_SCHEDULES, none_ok=True)
        check_choice("bc_objective", self.bc_objective, ("mse", "nll"))
        check_choice("cql_logsumexp", self.cql_logsumexp, ("per_repeat", "all"))
        check_choice("update_order", self.update_order, ("critic_first", "actor_first"), none_ok=True)
        check_ranges("agent", self)
        if self.cql_rho not in CQL_RHOS:
            raise OceanBenchError(f"unknown cql_rho {self.cql_rho!r}; valid: {', '.join(CQL_RHOS)}")


@dataclass(frozen=True)
class RolloutConfig:
    """Which rollout strategy fills the model buffer, and OCEAN's parameters (paper defaults).

    ``delta``: std of the exploration noise, or "random" for uniform actions in [-1, 1].
    ``u_T``: state-evaluation threshold, a number or "mean" (the batch mean). ``lam``: lambda.
    ``n``: exploration actions per state (not given in the paper).
    """

    strategy: str = "mbpo"
    n: int = 10
    delta: float | str = 0.5
    u_T: float | str = "mean"
    selection: str = "min"
    estimator: str = "max_aleatoric"
    #: "all": the estimators see every member, and max_aleatoric the whole output (next state and
    #: reward), as the paper's max_i and OfflineRL-Kit; "elites": the elites' next-state heads only
    uncertainty_scope: str = "all"
    #: exploration actions are clip(centre + N(0, delta^2)); "sample": centre ~ pi(.|s), drawn anew for
    #: each action (the paper's pi^e = pi + noise); "mean": the policy's deterministic action
    noise_centre: str = "sample"
    lam: float = 1.0
    #: when a model trajectory ends: "offlinerl_kit" (its termination functions: the env's rules plus
    #: a (-100, 100) bound on the state) or "env" (the Gymnasium env's own rules, see ocean_bench/envs.py)
    model_termination: str = "offlinerl_kit"
    #: u_max is computed once, from the trained model (Algorithm 1, line 3); True: again after every
    #: change of the model (RAMBO's adversarial updates)
    refresh_u_max: bool = False
    #: precision of the ensemble forward in rollouts and u_max: "fp32", or "bf16" (opt-in: ~3x faster
    #: on CPUs with AMX, changes numerics; see docs/speed.md)
    model_precision: str = "fp32"
    #: a rollout plugin's parameters, ``(name, value)`` pairs sorted by name with its defaults filled
    #: in, and its distribution and version (set from the installed plugin; empty for a built-in)
    params: tuple[tuple[str, Any], ...] = ()
    plugin: str = ""
    #: Figure 1: after training, roll ``figure_states`` dataset states ``figure_horizon`` steps in the
    #: run's model with its policy, uniform random actions and OCEAN's rule, and store them
    #: (``<suite>/_rollouts/``); None: no such rollouts. Maze tasks only (drawn on its x-y plane).
    figure_horizon: int | None = None
    figure_states: int = 200

    def __post_init__(self) -> None:
        if self.strategy in ROLLOUTS:
            refuse_params(self, "rollout", self.strategy)
        else:
            resolve_plugin(self, "rollout", self.strategy)
        if self.selection not in SELECTIONS:
            raise OceanBenchError(f"unknown selection {self.selection!r}; valid: {', '.join(SELECTIONS)}")
        if isinstance(self.delta, str) and self.delta != "random":
            raise OceanBenchError(f"delta must be a number or 'random', got {self.delta!r}")
        if isinstance(self.u_T, str) and self.u_T != "mean":
            raise OceanBenchError(f"u_T must be a number or 'mean', got {self.u_T!r}")
        check_ranges("rollout", self)
        check_precision("model_precision", self.model_precision)
        check_choice("uncertainty_scope", self.uncertainty_scope, UNCERTAINTY_SCOPES)
        check_choice("noise_centre", self.noise_centre, NOISE_CENTRES)
        check_choice("model_termination", self.model_termination, ("offlinerl_kit", "env"))
        from ocean_bench.dynamics.uncertainty import get_estimator

        get_estimator(self.estimator)


#: RunSpec fields that do not change results and so stay out of the config hash
NOT_HASHED = ("suite", "device", "checkpoint_every", "numerics")


@dataclass(frozen=True)
class RunSpec:
    """Everything one training run needs. Two specs with the same ``run_id`` give the same numbers."""

    data: DataSpec = field(default_factory=DataSpec)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    seed: int = 0
    profile: str = "paper"
    suite: str = "single"
    total_steps: int = 2_000_000
    eval_every: int = 10_000
    eval_episodes: int = 10
    final_eval_episodes: int = 100
    #: Tables 3-4's statistic: the mean of the last ``tail_evals`` evaluations, taken every
    #: ``tail_eval_every`` steps up to the final step (None: every ``eval_every``); the paper's protocol
    #: (OfflineRL-Kit evaluates every 1000 steps) is 10 evaluations in the last 10k steps
    tail_evals: int = 10
    tail_eval_every: int | None = None
    #: save a resumable checkpoint every this many steps (None: at every evaluation)
    checkpoint_every: int | None = None
    device: str = "cpu"
    #: the numeric path (:mod:`ocean_bench.numerics`): default | portable; recorded, not hashed (like the
    #: device and the thread count, it is part of the compute record)
    numerics: str = "default"

    def __post_init__(self) -> None:
        from ocean_bench.numerics import check_name

        check_ranges(None, self)
        check_device(self.device)
        check_name(self.numerics)
        if self.agent.algo not in ALGOS and not self.agent.plugin:
            raise OceanBenchError(f"unknown algo {self.agent.algo!r}; valid: {', '.join(ALGOS)}")
        if self.agent.algo in MODEL_FREE and (bad := model_options(self)):
            raise OceanBenchError(f"{self.agent.algo} is model-free (no dynamics model, no rollouts, all-real "
                                  f"batches): it takes no {', '.join(bad)}; those are for {', '.join(MODEL_BASED)}")
        from ocean_bench.data.tasks import get_task, is_minari_id

        if not is_minari_id(self.data.task):  # a local Minari id is looked up where its data are read,
            get_task(self.data.task)  # so that a store of runs on it can be read without them
        if self.rollout.figure_horizon is not None and get_task(self.data.task).env != "maze2d":
            raise OceanBenchError(f"rollout.figure_horizon: Figure 1's rollouts are drawn on the maze's x-y plane; "
                                  f"only for maze2d tasks (maze2d-umaze-v1), got task {self.data.task}")
        if self.checkpoint_every is not None and self.checkpoint_every % self.eval_every:
            raise OceanBenchError(f"checkpoint_every ({self.checkpoint_every}) must be a multiple of eval_every "
                                  f"({self.eval_every}): checkpoints are taken right after an evaluation")

    def to_dict(self) -> dict:
        return asdict(self)

    def hashed_config(self) -> str:
        """What :attr:`config_hash` hashes, as sorted JSON: the config without the suite name, the device,
        the numeric path and the checkpoint interval (a regression baseline keeps it to name changed keys)."""
        d = self.to_dict()
        for key in NOT_HASHED:
            d.pop(key)
        for section in {key.split(".")[0] for key in HASHED_IF_CHANGED}:
            d[section] = drop_unchanged(section, d[section])
        return json.dumps(d, sort_keys=True, default=str)

    @property
    def config_hash(self) -> str:
        """Hash of what changes results (see :meth:`hashed_config`)."""
        return hashlib.sha256(self.hashed_config().encode()).hexdigest()[:12]

    @property
    def rollout_name(self) -> str:
        """The rollout strategy, or "none" for a model-free algorithm (which rolls nothing out)."""
        return "none" if self.agent.algo in MODEL_FREE else self.rollout.strategy

    @property
    def algo_label(self) -> str:
        """The algo as result rows and cells name it: the algo, or an agent plugin with the parameters
        it sets other than its defaults (``mopo_std coef=1.0``)."""
        return variant_name("agent", self.agent.algo, self.agent.params)

    @property
    def rollout_label(self) -> str:
        """The rollout as result rows and cells name it: :attr:`rollout_name`, or a rollout plugin with
        the parameters it sets other than its defaults (``cautious quantile=0.3``)."""
        return self.rollout_name if self.rollout_name == "none" else variant_name(
            "rollout", self.rollout.strategy, self.rollout.params)

    @property
    def run_id(self) -> str:
        """``hopper-random-mopo-ocean-s0-<hash>``; a Minari id's slashes become dashes
        (``mujoco-hopper-simple-v0-mopo-ocean-s0-<hash>``)."""
        from ocean_bench.data.tasks import is_minari_id

        task = self.data.task.replace("/", "-") if is_minari_id(self.data.task) else self.data.task.replace("-v2", "")
        return f"{task}-{self.agent.algo}-{self.rollout_name}-s{self.seed}-{self.config_hash}"


def population_key(spec: RunSpec) -> str:
    """What the seeds of one population share: the whole spec but its seed (suite, device and
    checkpoint interval included), as canonical JSON. Specs with equal keys may train together."""
    d = spec.to_dict()
    d.pop("seed")
    return json.dumps(d, sort_keys=True, default=str)


def model_options(spec: RunSpec) -> list[str]:
    """The model-based settings ``spec`` sets (``section.field=value``): rollout settings other than
    the defaults, the model loop's agent fields that are None by default, a real ratio other than 1."""
    default = RolloutConfig()
    out = [f"rollout.{k}={v!r}" for k, v in asdict(spec.rollout).items() if getattr(default, k) != v]
    out += [f"agent.{k}={getattr(spec.agent, k)!r}" for k in MODEL_AGENT_FIELDS
            if AgentConfig.__dataclass_fields__[k].default is None and getattr(spec.agent, k) is not None]
    if spec.agent.real_ratio not in (None, 1.0):
        out.append(f"agent.real_ratio={spec.agent.real_ratio!r}")
    return out


def resolve_agent(cfg: AgentConfig) -> AgentConfig:
    """``cfg`` with its None fields of :data:`AGENT_RESOLVED` set to the algorithm's defaults
    (``ALGO_DEFAULTS``; plain SAC: ``SAC_DEFAULTS``). ``target_entropy`` may stay None (-|A|)."""
    defaults = ALGO_DEFAULTS.get(base_algo(cfg.algo), SAC_DEFAULTS)
    return replace(cfg, **{k: defaults[k] for k in AGENT_RESOLVED if getattr(cfg, k) is None and k in defaults})


def resolve_dynamics(cfg: DynamicsConfig, algo: str = "mopo") -> DynamicsConfig:
    """``cfg`` with its None fields set to the algorithm's defaults (``ALGO_DYNAMICS_DEFAULTS``);
    fields already set stay, so resolving twice changes nothing."""
    defaults = ALGO_DYNAMICS_DEFAULTS[base_algo(algo)]
    return replace(cfg, **{k: v for k, v in defaults.items() if getattr(cfg, k) is None})


def override(obj, **changes):
    """``dataclasses.replace`` that ignores ``None`` values."""
    changes = {k: v for k, v in changes.items() if v is not None}
    return replace(obj, **changes) if changes else obj
