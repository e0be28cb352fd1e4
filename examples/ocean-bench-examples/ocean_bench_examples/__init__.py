"""Example ocean-bench plugins (see docs/plugins.md): a rollout strategy and a base algorithm."""
