"""The tools that judge the code are pinned exactly, and the installed ones are the pinned ones: the
suite gives the same verdict on a fresh machine next month. Library dependencies stay ranges."""

import re
import tomllib
from importlib import metadata

import pytest
from conftest import ROOT

# Every tool whose verdict a test asserts, and the test that asserts it.
JUDGES = {
    "pytest": "the runner: markers, collection and the exit status",
    "ruff": "tests/unit/test_lint.py",
    "mypy": "tests/unit/test_types.py",
    "check-jsonschema": "tests/system/test_compose.py (its bundled compose-spec schema)",
    "mcap-protobuf-support": "the standard MCAP reader the logs must open with",
    "mkdocs": "tests/system/test_docs.py: mkdocs build --strict",
    "mkdocs-material": "the theme mkdocs build --strict renders",
    "mkdocstrings": "the API reference mkdocs build --strict renders",
    "mkdocstrings-python": "the docstring handler of the API reference",
    "griffelib": "reads the docstrings for the API reference (its warnings fail --strict)",
    "mkdocs-autorefs": "cross-references of the docs (an unresolved one fails --strict)",
    "pymdown-extensions": "the Markdown extensions the docs use",
    "markdown": "the Markdown the docs are rendered with",
    "openseespy": "tests/verification/test_bridge_import.py: the modes OpenSees computes",
}

_REQ = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*(.*)$")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirements(specs: list[str]) -> dict[str, str]:
    """Distribution name (normalised) -> its version specifier, of a list of requirement strings."""
    out = {}
    for spec in specs:
        m = _REQ.match(spec.split(";")[0])
        assert m, spec
        out[_norm(m.group(1))] = m.group(3).strip()
    return out


def unpinned(specs: list[str], judges) -> list[str]:
    """The judges of `judges` that `specs` does not pin with a single `==`."""
    reqs = requirements(specs)
    return [j for j in judges if not re.fullmatch(r"==\s*[0-9][0-9A-Za-z.+!-]*", reqs.get(_norm(j), ""))]


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_the_pin_check_names_an_unpinned_judge():
    """A judge with a range, with no version or missing altogether is reported (the check can fail)."""
    specs = ["ruff>=0.6", "mypy", "pytest==9.2.0", "numpy>=1.26"]
    assert unpinned(specs, ["ruff", "mypy", "pytest", "check-jsonschema"]) == [
        "ruff",
        "mypy",
        "check-jsonschema",
    ]


def test_every_judge_is_pinned_exactly_in_the_test_extra():
    """pyproject.toml's `test` extra pins each judge with `==` (the README's test command and .ci/run
    install that extra)."""
    assert unpinned(_project()["optional-dependencies"]["test"], JUDGES) == []


@pytest.mark.parametrize("judge", sorted(JUDGES))
def test_the_installed_judge_is_the_pinned_one(judge):
    """The version installed here is the pinned one: a stale environment is named, not trusted."""
    pin = requirements(_project()["optional-dependencies"]["test"])[_norm(judge)].removeprefix("==")
    try:
        installed = metadata.version(judge)
    except metadata.PackageNotFoundError:
        pytest.fail(f"{judge} is not installed: pip install -e '.[test]'")
    assert installed == pin, f"{judge} {installed} is installed, the suite is pinned to {pin}"


def test_library_dependencies_are_ranges_with_lower_bounds():
    """The project's own dependencies are ranges (`>=`), never exact pins: users' environments
    resolve them; only the judges are pinned."""
    for name, spec in requirements(_project()["dependencies"]).items():
        assert spec.startswith(">="), f"{name}: {spec!r}"
        assert "==" not in spec, f"{name}: {spec!r}"


def test_ci_runs_the_readme_test_command():
    """.ci/run installs the test extra and runs the very test command the README gives."""
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = "pip install -e '.[test]' && python3 -m pytest -q"
    assert command in readme
    assert "pip install --quiet -e '.[test]'" in ci
    assert re.search(r"^python3 -m pytest -q( |$)", ci, re.M), ci
