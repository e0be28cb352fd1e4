"""constraints.txt (the exact versions for exact reproduction) stays in step with pyproject.toml: every
requirement, of the package and of each extra, is pinned there to a version the requirement allows."""

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


def _name(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(text: str) -> dict[str, Version]:
    """``name==version`` lines of a constraints file (comments and blank lines skipped)."""
    out = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, version = line.partition("==")
            assert sep, f"constraints.txt: {line!r} is not name==version"
            out[_name(name)] = Version(version)
    return out


def stale(pyproject: dict, pinned: dict[str, Version]) -> list[str]:
    """The requirements of ``pyproject`` that ``pinned`` lacks or pins to a version they do not allow."""
    project = pyproject["project"]
    reqs = [*project["dependencies"], *(r for extra in project["optional-dependencies"].values() for r in extra)]
    bad = []
    for text in reqs:
        req = Requirement(text)
        got = pinned.get(_name(req.name))
        if got is None or not req.specifier.contains(got, prereleases=True):
            bad.append(f"{text} (pinned: {got})")
    return bad


def test_every_requirement_is_pinned_to_a_version_it_allows():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert stale(pyproject, pins((ROOT / "constraints.txt").read_text())) == []


def test_a_requirement_out_of_step_with_its_pin_is_found():
    pyproject = {"project": {"dependencies": ["mujoco>=4.3", "numpy>=1.24"], "optional-dependencies": {"x": ["ray"]}}}
    assert stale(pyproject, {"mujoco": Version("4.2.0"), "numpy": Version("2.4.6")}) == [
        "mujoco>=4.3 (pinned: 4.2.0)", "ray (pinned: None)"]


def test_the_ci_script_and_the_readme_install_with_the_constraints():
    assert "-c constraints.txt" in (ROOT / ".ci" / "run").read_text()
    assert "-c constraints.txt" in (ROOT / "README.md").read_text()
