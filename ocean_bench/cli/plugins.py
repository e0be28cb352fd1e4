"""``ocean-bench plugins``: the installed plugins, and ``--check`` of one."""

from __future__ import annotations

import typer
from rich.markup import escape

from ocean_bench import OceanBenchError
from ocean_bench.cli.common import app, console, fail, plugin_params


@app.command("plugins")
def plugins_cmd(
    check: str = typer.Option(None, metavar="NAME", help="Run the rules every built-in passes (seed p of a "
                              "population as alone; no host reads in a rollout; a resume gives the same "
                              "numbers) on plugin NAME, and print which hold."),
    param: list[str] = typer.Option(None, metavar="KEY=VALUE", help="With --check: a parameter of the plugin "
                                    "(repeatable; default: its defaults)."),
) -> None:
    """The installed plugins (entry points ocean_bench.rollouts and ocean_bench.agents): name, kind,
    distribution and version, parameters with defaults, and the --check status. A plugin that cannot be
    used is listed with its error; it fails only the runs that use it."""
    from rich.table import Table

    from ocean_bench import plugins
    from ocean_bench.config import ALGOS, ROLLOUTS, check_like
    from ocean_bench.plugin_check import RULES, read_status, run_check

    if check is not None:
        try:
            kinds = [k for k in plugins.GROUPS if any(p.name == check for p in plugins.declared(k))]
            params = plugin_params(kinds[0], check, param or []) if kinds else ()
            kind, outcome = run_check(check, params)
        except OceanBenchError as exc:
            fail(exc)
        for rule in RULES:
            ok = outcome[rule] == "pass"
            console.print(f"[{'green' if ok else 'red'}]{'holds' if ok else 'fails'}[/] {rule}"
                          + ("" if ok else escape(f": {outcome[rule][len('fail: '):]}")), highlight=False,
                          soft_wrap=True)
        held = sum(v == "pass" for v in outcome.values())
        console.print(escape(f"{kind} plugin {check}: {held} of {len(RULES)} rules hold"))
        if held < len(RULES):
            raise typer.Exit(1)
        return
    status = read_status()
    table = Table(title="ocean-bench plugins")
    for col in ("name", "kind", "distribution", "parameters (defaults)", "check", "problem"):
        table.add_column(col, overflow="fold")
    rows = 0
    for kind in plugins.GROUPS:
        for p in plugins.declared(kind):
            rows += 1
            problem, params, checked = "", "", "not run"
            try:
                plugins.find(kind, p.name, ROLLOUTS if kind == "rollout" else ALGOS)  # a duplicate, a built-in's name
                cls = plugins.load(p)
                if kind == "agent":
                    check_like(p)
                params = ", ".join(f"{k}={v!r}" for k, v in plugins.param_defaults(cls).items()) or "none"
                rec = status.get(f"{kind}:{p.name}")
                if rec:
                    held = sum(v == "pass" for v in rec["rules"].values())
                    fresh = (rec.get("identity"), rec.get("source_sha256")) == (p.identity,
                                                                                plugins.source_digest(cls))
                    checked = f"{held}/{len(rec['rules'])} hold" + ("" if fresh else " (for other code: run again)")
            except OceanBenchError as exc:
                problem = str(exc)
            table.add_row(escape(p.name), kind, escape(p.identity), escape(params), checked, escape(problem))
    if not rows:
        console.print("no plugins installed (entry-point groups: " + ", ".join(plugins.GROUPS.values()) + ")")
        return
    console.print(table)

