"""Bad input never crashes, never lies: exit code 2, one line naming the bad thing and what is allowed,
no traceback, and nothing in the results store or the cache changed."""

import os
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from report_fixtures import write_synthetic_run
from typer.testing import CliRunner

from ocean_bench.cli import app

runner = CliRunner()


def _snapshot(*roots: Path) -> dict:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for r in roots if r.exists()
            for p in r.rglob("*") if p.is_file()}


def _suite(tmp_path, body: str, name="bad.toml", seeds="1") -> Path:
    p = tmp_path / name
    p.write_text(f'profile = "test"\nseeds = {seeds}\n' + textwrap.dedent(body))
    return p


MATRIX = '[[matrix]]\ntask = "hopper-random-v2"\nalgo = "mopo"\nrollout = "mbpo"\n'


def _check(tmp_path, args: list[str], needles: list[str]) -> None:
    """Run the CLI with ``args`` ({res}, {suite} ... filled in by the caller); assert the clean error."""
    res = tmp_path / "res"
    cache = Path(os.environ["OCEAN_BENCH_CACHE"])
    before = _snapshot(res, cache)
    out = runner.invoke(app, args)
    lines = [ln for ln in out.output.splitlines() if ln.strip()]
    assert out.exit_code == 2, out.output
    assert out.exception is None or isinstance(out.exception, SystemExit), repr(out.exception)
    assert "Traceback" not in out.output
    assert len(lines) == 1 and lines[0].startswith("error: "), out.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert _snapshot(res, cache) == before


@pytest.fixture
def store(tmp_path):
    """A results store with one finished run (a final row) of suite 'bad' at its spec's run id."""
    from ocean_bench.store import write_run
    from ocean_bench.suites import load_suite

    res = tmp_path / "res"
    (sp,) = load_suite(str(_suite(tmp_path, MATRIX))).specs
    rid = write_synthetic_run(res, "bad", "hopper-random-v2", "mopo", "mbpo", 0, [1.0, 2.0], profile="test")
    df = pd.read_parquet(res / "bad" / "runs" / f"{rid}.parquet")
    (res / "bad" / "runs" / f"{rid}.parquet").unlink()
    write_run(res, "bad", sp.run_id, df.assign(run_id=sp.run_id, config_hash=sp.config_hash))
    return res


# --- class 4: numbers out of range, the same check for the CLI and for suite files ---------------------
RUN_SINGLE = [
    (["--steps", "0"], ["total_steps must be >= 1", "0"]),
    (["--steps", "-5"], ["total_steps must be >= 1", "-5"]),
    (["--lambda", "-1"], ["rollout.lam must be > 0", "-1"]),
    (["--lambda", "0"], ["rollout.lam must be > 0"]),
    (["--lambda", "nan"], ["rollout.lam must be > 0", "nan"]),
    (["--lambda", "inf"], ["rollout.lam must be > 0", "inf"]),
    (["--rollout-length", "-2"], ["agent.rollout_length must be >= 1", "-2"]),
    (["--rollout-length", "0"], ["agent.rollout_length must be >= 1", "0"]),
    (["--delta", "-1"], ["rollout.delta must be > 0", "-1"]),
    (["--delta", "0"], ["rollout.delta must be > 0"]),
    (["--u-t", "-1"], ["rollout.u_T must be >= 0", "-1"]),
    (["--seed", "-1"], ["seed must be >= 0", "-1"]),
    (["--n-explore", "0"], ["rollout.n must be in [1, 1000]", "0"]),
    (["--n-explore", "1001"], ["rollout.n must be in [1, 1000]", "1001"]),
    (["--penalty-coef", "-1"], ["agent.penalty_coef must be >= 0", "-1"]),
    # class 6: devices
    (["--device", "foo"], ["unknown device 'foo'", "cpu, cuda"]),
    (["--device", "cuda:99"], ["cuda:99"]),
]


@pytest.mark.parametrize("args,needles", RUN_SINGLE, ids=[" ".join(a) for a, _ in RUN_SINGLE])
def test_run_single_refuses_before_any_work(tmp_path, args, needles):
    _check(tmp_path, ["run", "single", "--profile", "test", *args, "--results", str(tmp_path / "res")], needles)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_without_a_gpu(tmp_path):
    _check(tmp_path, ["run", "single", "--device", "cuda", "--results", str(tmp_path / "res")],
           ["device 'cuda'", "no CUDA GPU"])


SUITE_VALUES = [
    ('[defaults.agent]\nbatch_size = 0\n', ["agent.batch_size must be >= 1", "0"]),
    ('[defaults.rollout]\nlam = -1\n', ["rollout.lam must be > 0"]),
    ('[defaults.dynamics]\nholdout_ratio = 1.5\n', ["dynamics.holdout_ratio must be in (0, 1)", "1.5"]),
    ('[defaults.dynamics]\nnum_elites = 9\n', ["dynamics.num_elites (9) must be <= dynamics.num_members (7)"]),
    ('[defaults.agent]\ngamma = 2\n', ["agent.gamma must be in [0, 1]", "2"]),
    ('[defaults.agent]\nhidden = [256, 0]\n', ["agent.hidden must be in [1, 4096]", "(256, 0)"]),
    ('[defaults.agent]\nreal_ratio = 1.5\n', ["agent.real_ratio must be in [0, 1]"]),
    ('[defaults.agent]\nhidden = []\n', ["agent.hidden needs at least one value"]),
    ('[defaults.dynamics]\nhidden = [200, 200]\n', ["dynamics.weight_decay has 5 values", "= 3"]),
    ('[defaults.dynamics]\nweight_decay = [-1.0, 0, 0, 0, 0]\n', ["dynamics.weight_decay must be >= 0"]),
    ('[defaults.agent]\nactor_lr = 0\n', ["agent.actor_lr must be > 0"]),
    ('[defaults.rollout]\ndelta = -0.1\n', ["rollout.delta must be > 0"]),
    ('"rollout.n" = 0\n', ["rollout.n must be in [1, 1000]"]),
    ('"rollout.n" = 1001\n', ["rollout.n must be in [1, 1000]", "1001"]),
    ('"data.seed" = -1\n', ["data.seed must be >= 0"]),
    # class 9: every value is checked when the suite expands, so --dry-run refuses it
    ('source = "nope"\n', ["unknown data source 'nope'", "builtin, d4rl"]),
    ('[defaults.agent]\ncql_rho = "both"\n', ["unknown cql_rho 'both'", "mix, model"]),
    ('device = "foo"\n', ["unknown device 'foo'"]),
]


@pytest.mark.parametrize("body,needles", SUITE_VALUES, ids=[b.strip().replace("\n", " ") for b, _ in SUITE_VALUES])
def test_suite_value_out_of_range_fails_at_dry_run(tmp_path, body, needles):
    suite = _suite(tmp_path, MATRIX + body)
    for cmd in (["run", "suite", str(suite), "--dry-run"], ["status", str(suite)]):
        _check(tmp_path, [*cmd, "--results", str(tmp_path / "res")], [str(suite), *needles])


@pytest.mark.parametrize("seeds,needles", [("-1,-2", ["--seeds", "-1,-2", ">= 0"]), ("0", ["--seeds must be >= 1"]),
                                           (",,", ["--seeds expects N or a comma list"])])
def test_cli_seeds_out_of_range(tmp_path, seeds, needles):
    suite = _suite(tmp_path, MATRIX)
    _check(tmp_path, ["run", "suite", str(suite), "--seeds", seeds, "--results", str(tmp_path / "res")], needles)


def test_suite_file_negative_seed(tmp_path):
    suite = _suite(tmp_path, MATRIX, seeds="[-1]")
    _check(tmp_path, ["run", "suite", str(suite), "--dry-run"], [str(suite), "seeds", ">= 0"])


CLI_NUMBERS = [
    (["regress", "{suite}", "--baseline", "{base}", "--alpha", "2"], ["--alpha must be in (0, 1)", "2"]),
    (["regress", "{suite}", "--baseline", "{base}", "--alpha", "0"], ["--alpha must be in (0, 1)"]),
    (["regress", "{suite}", "--baseline", "{base}", "--abs-floor", "-5"], ["--abs-floor must be >= 0", "-5"]),
    (["bench", "--seconds", "0"], ["--seconds must be > 0"]),
    (["bench", "--seconds", "-1"], ["--seconds must be > 0"]),
    (["data", "info", "hopper-random-v2", "--source", "builtin", "--size", "0"],
     ["data.size must be in [1, 10000000]"]),
    (["data", "info", "hopper-random-v2", "--source", "builtin", "--size", "1000000000000"],
     ["data.size must be in [1, 10000000]", "1000000000000"]),
    (["data", "generate", "hopper-random-v2", "--size", "0"], ["--size must be in [1, 10000000]"]),
    (["data", "generate", "hopper-random-v2", "--size", "1000000000000"], ["--size must be in [1, 10000000]"]),
    (["bench", "--population", "1000000000000"], ["--population must be in [1, 1024]", "1000000000000"]),
    (["bench", "--population", "0"], ["--population must be in [1, 1024]"]),
    (["data", "generate", "hopper-random-v2", "--seed", "-1"], ["--seed must be >= 0"]),
]


@pytest.mark.parametrize("args,needles", CLI_NUMBERS, ids=[" ".join(a) for a, _ in CLI_NUMBERS])
def test_cli_only_numbers_out_of_range(tmp_path, store, args, needles):
    suite = _suite(tmp_path, MATRIX)
    base = tmp_path / "base.parquet"
    args = [a.format(suite=suite, base=base) for a in args]
    if args[0] == "regress":
        args += ["--results", str(store)]
    _check(tmp_path, args, needles)
    assert not base.exists()


# --- class 6: unwritable places (a regular file where a folder must be: refused even for root) -------
def test_unwritable_results_folder_is_refused_before_training(tmp_path):
    blocker = tmp_path / "res"
    blocker.mkdir()
    (blocker / "single").write_text("a file where the suite folder goes")
    _check(tmp_path, ["run", "single", "--profile", "test", "--results", str(blocker)], ["cannot write", "single"])
    suite = _suite(tmp_path, MATRIX)
    (blocker / "bad").write_text("a file where the suite folder goes")
    _check(tmp_path, ["run", "suite", str(suite), "--results", str(blocker)], ["cannot write", "bad"])


@pytest.mark.parametrize("what", ["report --out", "regress --junit", "regress --update-baseline"])
def test_unwritable_outputs_are_one_line(tmp_path, store, what):
    suite = _suite(tmp_path, MATRIX)
    wall = tmp_path / "wall"
    wall.write_text("a file, not a folder")
    base = tmp_path / "base.parquet"
    if what == "report --out":
        args = ["report", "bad", "--results", str(store), "--out", str(wall / "reports")]
        needles = ["cannot write the report", str(wall)]
    else:
        args = ["regress", str(suite), "--results", str(store)]
        if what == "regress --junit":
            assert runner.invoke(app, [*args, "--baseline", str(base), "--update-baseline"]).exit_code == 0
            args += ["--baseline", str(base), "--junit", str(wall / "j.xml")]
            needles = ["cannot write the JUnit report", str(wall)]
        else:
            args += ["--baseline", str(wall / "b.parquet"), "--update-baseline"]
            needles = ["cannot write the baseline", str(wall)]
    _check(tmp_path, args, needles)


# --- class 7: error text is printed as it is, never read as rich markup -----------------------------
@pytest.mark.parametrize("name", ["x[/x]", "[red]y", "[bold]z[/bold]"])
def test_suite_path_with_brackets_is_printed_as_it_is(tmp_path, name):
    path = str(tmp_path / name / "s.toml")
    _check(tmp_path, ["run", "suite", path, "--dry-run"], [f"suite file {path} does not exist"])
    _check(tmp_path, ["status", path], [f"suite file {path} does not exist"])


def test_markup_in_a_message_is_printed_as_it_is(tmp_path):
    suite = _suite(tmp_path, "")
    _check(tmp_path, ["run", "suite", str(suite), "--dry-run"], ["needs at least one [[matrix]] block"])


# --- class 5: data that are well-formed but empty or wrong -------------------------------------------
def _d4rl_file(tmp_path, monkeypatch, change):
    from h5_fixtures import d4rl_arrays, write_d4rl

    from ocean_bench.data.d4rl import d4rl_path

    monkeypatch.setenv("D4RL_DATASET_DIR", str(tmp_path / "d4rl"))
    arrays = d4rl_arrays()
    change(arrays)
    return write_d4rl(d4rl_path("hopper-medium-replay-v2"), arrays)


def _all_timeouts(a):
    a["terminals"][:] = False
    a["timeouts"][:] = True


BAD_DATA = {
    "every step a timeout": (_all_timeouts, ["no transitions"]),
    "observations as strings": (lambda a: a.update(observations=a["observations"].astype("S8")),
                                ["observations has dtype", "expected a float array"]),
    "int rewards": (lambda a: a.update(rewards=a["rewards"].astype(np.int64)), ["rewards has dtype int64"]),
    "actions x1000": (lambda a: a.update(actions=a["actions"] * 1000), ["actions lie in", "bounds [-1, 1]"]),
}


@pytest.mark.parametrize("case", list(BAD_DATA))
def test_d4rl_data_that_cannot_train_are_refused_by_data_info(tmp_path, monkeypatch, case):
    change, needles = BAD_DATA[case]
    path = _d4rl_file(tmp_path, monkeypatch, change)
    _check(tmp_path, ["data", "info", "hopper-medium-replay-v2", "--source", "d4rl"], [str(path), *needles])


@pytest.mark.parametrize("case", ["actions x1000", "every step a timeout"])
def test_a_run_on_unusable_data_fails_before_training_and_caches_nothing(tmp_path, monkeypatch, case):
    change = {"actions x1000": lambda a: a.update(actions=a["actions"] * 1000),
              "every step a timeout": _all_timeouts}[case]
    _d4rl_file(tmp_path, monkeypatch, change)
    cache = Path(os.environ["OCEAN_BENCH_CACHE"])
    models = _snapshot(cache / "dynamics")
    out = runner.invoke(app, ["run", "single", "--task", "hopper-medium-replay-v2", "--source", "d4rl",
                              "--profile", "test", "--results", str(tmp_path / "res")])
    err = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.exit_code == 2 and "Traceback" not in out.output, out.output
    assert len(err) == 1 and err[0].startswith("error: ")
    assert ("outside the tasks' bounds [-1, 1]" if case == "actions x1000" else "no transitions") in err[0]
    assert _snapshot(cache / "dynamics") == models  # no model trained on the bad data
    assert not list((tmp_path / "res").rglob("*.parquet"))  # the manifest records the failure, nothing else


def test_too_few_transitions_are_refused_before_the_dynamics_model_trains(tmp_path):
    from dataclasses import replace

    from ocean_bench import OceanBenchError
    from ocean_bench.config import DataSpec, RunSpec
    from ocean_bench.profiles import apply_profile
    from ocean_bench.train import run

    spec = apply_profile(RunSpec(data=DataSpec(size=3)), "test")
    spec = replace(spec, data=replace(spec.data, size=3))
    cache = Path(os.environ["OCEAN_BENCH_CACHE"])
    models = _snapshot(cache / "dynamics")
    with pytest.raises(OceanBenchError, match="has 3 transitions; a run needs at least 6"):
        run(spec, tmp_path / "res")
    assert _snapshot(cache / "dynamics") == models


def test_every_range_names_a_config_field():
    """RANGES keys are ``section.field`` of the config dataclasses (a renamed field cannot go unchecked)."""
    from dataclasses import fields

    from ocean_bench.config import RANGES, RunSpec
    from ocean_bench.suites import SECTIONS

    for key in RANGES:
        section, _, name = key.rpartition(".")
        assert name in {f.name for f in fields(SECTIONS[section] if section else RunSpec)}, key


@pytest.mark.parametrize("content", [b"\xff\xfe\x00 not text", b"[[matrix]\n"], ids=["not UTF-8", "not TOML"])
def test_a_suite_file_that_is_not_toml_text(tmp_path, content):
    suite = tmp_path / "bin.toml"
    suite.write_bytes(content)
    _check(tmp_path, ["run", "suite", str(suite), "--dry-run"], [str(suite), "not valid TOML"])


def test_a_folder_named_like_a_suite_file(tmp_path):
    (tmp_path / "dir.toml").mkdir()
    _check(tmp_path, ["run", "suite", str(tmp_path / "dir.toml"), "--dry-run"], ["dir.toml", "cannot be read"])


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_population_must_be_an_integer_of_at_least_one(tmp_path, value):
    """Refused before any work: nothing trained, nothing written."""
    suite = _suite(tmp_path, MATRIX)
    _check(tmp_path, ["run", "suite", str(suite), "--population", value, "--results", str(tmp_path / "res")],
           ["--population", "integer >= 1", repr(value)])


# --- issue 32: suite values of the wrong kind (a list or table where one value goes) -----------------
SUITE_KINDS = [
    ('profile = ["test", "smoke"]\nseeds = 1\n', ["profile", "['test', 'smoke']", "expected one string", "smoke"]),
    ('profile = {name = "test"}\nseeds = 1\n', ["profile", "expected one string"]),
    ('profile = "test"\ndescription = ["a", "b"]\nseeds = 1\n', ["description", "expected one string"]),
    ('profile = "test"\nseeds = [true]\n', ["seeds", "[True]", "ints >= 0"]),
    ('profile = "test"\nseeds = 1001\n', ["seeds", "1001", "[1, 1000]"]),
    ('profile = "test"\nseeds = 1\n[paper_total_steps]\nmopo = true\n', ["paper_total_steps", "positive int"]),
    ('profile = "test"\nseeds = 1\n[paper_total_steps]\nmopp = 5\n', ["paper_total_steps", "mopo, combo"]),
]


KIND_IDS = ["profile list", "profile table", "description list", "seeds bool", "seeds 1001", "steps bool",
            "steps unknown algo"]


@pytest.mark.parametrize("head,needles", SUITE_KINDS, ids=KIND_IDS)
def test_suite_value_of_the_wrong_kind_is_one_line(tmp_path, head, needles):
    suite = tmp_path / "kinds.toml"
    suite.write_text(head + MATRIX)
    for cmd in (["status", str(suite)], ["run", "suite", str(suite), "--dry-run"], ["run", "suite", str(suite)]):
        _check(tmp_path, [*cmd, "--results", str(tmp_path / "res")], [str(suite), *needles])


@pytest.mark.parametrize("seeds", ["1001", ",".join(map(str, range(1001)))], ids=["N", "list"])
def test_cli_seeds_have_a_bound(tmp_path, seeds):
    suite = _suite(tmp_path, MATRIX)
    for cmd in (["status", str(suite)], ["run", "suite", str(suite), "--dry-run"]):
        _check(tmp_path, [*cmd, "--seeds", seeds, "--results", str(tmp_path / "res")], ["--seeds", "1000"])


# --- issue 32: a read-only store whose runs are all done is only read -------------------------------
@pytest.fixture
def read_only(monkeypatch):
    """``make(root)``: no file can be created under ``root`` any more, root user included (chmod, plus the
    immutable flag where the user is root; where neither holds, the store's writes are made to fail)."""
    import subprocess

    frozen: list[Path] = []
    folders: list[Path] = []

    def make(root: Path) -> None:
        folders.extend([root, *(p for p in root.rglob("*") if p.is_dir())])
        for d in folders:
            d.chmod(0o555)
        if os.geteuid() == 0:
            for d in folders:
                if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode == 0:
                    frozen.append(d)
        try:
            (root / ".probe").write_bytes(b"")
        except OSError:
            return
        (root / ".probe").unlink()

        def refuse(path, write):
            raise PermissionError(13, "Permission denied", str(path))

        monkeypatch.setattr("ocean_bench.store.write_atomic", refuse)

    yield make
    for d in frozen:
        subprocess.run(["chattr", "-i", str(d)], capture_output=True)
    for d in folders:
        d.chmod(0o755)


def test_run_suite_on_a_read_only_store_whose_runs_are_all_done(tmp_path, read_only):
    from ocean_bench.store import write_manifest, write_run
    from ocean_bench.suites import load_suite

    res = tmp_path / "res"
    suite = _suite(tmp_path, MATRIX, seeds="2")
    for sp in load_suite(str(suite)).specs:
        rid = write_synthetic_run(tmp_path / "src", "bad", "hopper-random-v2", "mopo", "mbpo", sp.seed, [1.0, 2.0],
                                  profile="test")
        df = pd.read_parquet(tmp_path / "src" / "bad" / "runs" / f"{rid}.parquet")
        write_run(res, "bad", sp.run_id, df.assign(run_id=sp.run_id, config_hash=sp.config_hash))
        write_manifest(res, "bad", sp.run_id, {"status": "done"})
    before = _snapshot(res)
    read_only(res)
    out = runner.invoke(app, ["run", "suite", str(suite), "--results", str(res)])
    assert out.exit_code == 0, out.output
    assert "2 runs, 2 already done, 0 to run" in out.output and "error" not in out.output
    assert _snapshot(res) == before
    # a run still to train is refused before any work: its result could not be written
    _check(tmp_path, ["run", "suite", str(suite), "--seeds", "3", "--results", str(res)], ["cannot write", str(res)])
    assert _snapshot(res) == before
