"""Every example of README.md and docs/*.md runs (or, marked `no-run: why`, is checked as
text): docs_harness.py does the work; here one test per page, and tests that the harness
fails on a broken example."""

import os
import textwrap
from pathlib import Path

import pytest

import docs_harness as h

REQUIRE_FEATURES = os.environ.get("SHOAL_REQUIRE_FEATURES") == "1"


@pytest.fixture(scope="module")
def features(supervisor):
    return h.build_features(supervisor)


@pytest.mark.parametrize(
    "page",
    [pytest.param(p, marks=[pytest.mark.features] if h.needs_a_feature(p) else []) for p in h.pages()],
    ids=lambda p: p.relative_to(h.ROOT).as_posix(),
)
def test_every_example_of_the_page_runs(page, tmp_path, supervisor, features):
    p = h.run_page(page, tmp_path / "page", supervisor, features, REQUIRE_FEATURES)
    for message in p.not_run:
        print(message)


def test_every_page_is_listed_in_the_manual_index():
    index = (h.ROOT / "docs" / "README.md").read_text()
    for page in sorted((h.ROOT / "docs").glob("*.md")):
        if page.name != "README.md":
            assert f"({page.name})" in index, f"docs/README.md does not link {page.name}"


def test_ci_runs_the_readme_commands_as_written():
    """The README's two commands (tagged `ci`) are what .ci/run runs first, taken from the
    README itself."""
    ci = h.ci_blocks()
    assert len(ci) == 2, [b.where for b in ci]
    build, tests = (b.text for b in ci)
    assert "cargo build --release" in build and "target/release/supervisor" in build
    assert "cargo nextest run --release" in tests and "pytest" in tests
    assert "cargo test --release --doc" in tests
    script = (h.ROOT / ".ci" / "run").read_text()
    assert "readme_command 1" in script and "readme_command 2" in script


def test_the_readme_front_page_is_short():
    lines = (h.ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 260, f"README.md has {len(lines)} lines: the manual belongs in docs/"


def write(tmp_path: Path, text: str) -> Path:
    page = tmp_path / "page.md"
    page.write_text(textwrap.dedent(text))
    return page


@pytest.mark.parametrize(
    "text, message",
    [
        ("```sh\nfalse\n```\n", "exit status 1"),
        ("```sh\ntarget/release/supervisor --topology topologies/nope.toml --in-process\n```\n", "exit status 2"),
        ("```python\nundefined_name + 1\n```\n", "NameError"),
        ("```python\nimport shoal\nshoal.run(topology='ring:5', duration_s=-1)\n```\n", "InputError"),
        ("```toml kind=scenario\nduration_s = 'long'\n```\n", "not a valid scenario"),
        ("```toml kind=sweep\nname = 'x'\n[axes]\n\"controller.nope\" = [1.0]\n```\n", "not a valid sweep"),
        ("```toml\na = \n```\n", "not TOML"),
        ("```sh no-run: elsewhere\ntarget/release/supervisr --help\n```\n", "no binary of the build"),
        ("```sh no-run: elsewhere\ncat sweeps/missing.toml\n```\n", "does not exist"),
        ("```sh no-run: elsewhere\nif then fi\n```\n", "not valid shell"),
        ("```sh no-run:\nls\n```\n", "needs a reason"),
        ("```bash\nls\n```\n", "unknown block language"),
        ("```sh fast\nls\n```\n", "unknown tag"),
        ("```sh\nls\n", "never closed"),
        ("```rust\nfn main() {}\n```\n", "does not include as doctests"),
        ("```rust no-run: a fragment\nfn main() {}\n```\n", "names the file it shows"),
        (
            "```rust file=examples/custom_law/src/lib.rs no-run: a fragment\nfn not_there() {}\n```\n",
            "not in examples/custom_law/src/lib.rs as written",
        ),
    ],
)
def test_a_broken_example_fails_naming_its_line(tmp_path, supervisor, features, text, message):
    page = write(tmp_path, text)
    with pytest.raises(h.DocsError, match=message) as e:
        h.run_page(page, tmp_path / "scratch", supervisor, features, False)
    assert "page.md:1" in str(e.value)


def test_blocks_share_the_scratch_directory_and_the_python_namespace(tmp_path, supervisor, features):
    page = write(
        tmp_path,
        """\
        Text.

        ```toml file=my/chain.toml kind=topology
        agents = 5
        edges = [{ from = 0, to = 1 }, { from = 1, to = 2 }, { from = 2, to = 3 }, { from = 3, to = 4 }, { from = 4, to = 5 }]
        ```

        1. A step in a list:
           ```sh
           target/release/supervisor --topology my/chain.toml --duration-s 0.1 \\
               --in-process --out runs/x --quiet
           test -f runs/x/summary.json
           ```
        ```python
        import json
        sha = json.load(open("runs/x/summary.json"))["final_state_sha256"]
        ```
        ```python
        assert len(sha) == 64
        ```
        ```sh features=no-such-feature
        false
        ```
        """,
    )
    p = h.run_page(page, tmp_path / "scratch", supervisor, features, False)
    assert len(p.namespace["sha"]) == 64
    assert len(p.not_run) == 1 and "no-such-feature" in p.not_run[0]
    with pytest.raises(h.DocsError, match="no-such-feature"):
        h.run_page(page, tmp_path / "again", supervisor, features, True)
