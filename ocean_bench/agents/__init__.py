"""Base agents. None of them knows which rollout strategy fills its model buffer.

The model-free baselines (``MODEL_FREE``: CQL, TD3+BC, IQL) have the same interface as far as the
loop uses it (``update``, ``set_step``, ``act``, ``diagnostics``, ``state_dict``) and, instead of the
model hooks, ``fit_dataset(ds) -> dict``: dataset statistics they need (state normalisation, reward
scale), called before training, fresh or resumed; the dict is recorded with the run's settings."""

from __future__ import annotations

from ocean_bench import OceanBenchError, plugins
from ocean_bench.config import ALGOS, AgentConfig, find_plugin


def make_agent(cfg: AgentConfig, obs_dim: int, act_dim: int, settings: dict, device: str = "cpu",
               seeds: list[int] | tuple[int, ...] = (0,)):
    """The agent for ``cfg.algo`` (one of ``ALGOS``, or an agent plugin) for a population of ``seeds``
    (one: a single run); ``settings``: the run's resolved per-task values (see
    :func:`ocean_bench.train.resolved_settings`). A plugin's class is built as
    ``cls(cfg, obs_dim, act_dim, settings, params, device, seeds)``, ``params`` its ``Params`` instance."""
    if cfg.algo not in ALGOS and cfg.plugin:
        cls = plugins.load(find_plugin("agent", cfg.algo))
        return cls(cfg, obs_dim, act_dim, settings, plugins.make_params(cls, cfg.params), device, seeds)
    if cfg.algo == "mopo":
        from ocean_bench.agents.mopo import MOPO

        return MOPO(cfg, obs_dim, act_dim, settings["penalty_coef"], device, seeds=seeds)
    if cfg.algo == "combo":
        from ocean_bench.agents.combo import COMBO

        return COMBO(cfg, obs_dim, act_dim, settings["cql_weight"], settings["real_ratio"], device, seeds=seeds)
    if cfg.algo == "rambo":
        from ocean_bench.agents.rambo import RAMBO

        return RAMBO(cfg, obs_dim, act_dim, settings["adv_weight"], settings["rollout_length"], device, seeds=seeds)
    if cfg.algo == "cql":
        from ocean_bench.agents.cql import CQL

        return CQL(cfg, obs_dim, act_dim, settings["cql_weight"], device, seeds=seeds)
    if cfg.algo == "td3bc":
        from ocean_bench.agents.td3bc import TD3BC

        return TD3BC(cfg, obs_dim, act_dim, device, seeds=seeds)
    if cfg.algo == "iql":
        from ocean_bench.agents.iql import IQL

        return IQL(cfg, obs_dim, act_dim, device, seeds=seeds)
    raise OceanBenchError(f"unknown algo {cfg.algo!r}; valid: {', '.join(ALGOS)}")
