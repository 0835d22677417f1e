"""The docs' examples as tests: every fenced block of README.md and docs/*.md is run or checked
(docs/README.md, "Examples that run", says how a block is marked).

A page's blocks run in document order in a scratch directory of their own that holds the
checkout's input folders (topologies/, scenarios/, sweeps/, examples/, python/, docs/) and
the build's binaries at target/release/, as a user's clone would; the page's Python blocks
share one namespace; an iceoryx2 prefix and root of the page's own (SHOAL_IOX_PREFIX,
SHOAL_IOX_ROOT, which the supervisor and the Python package take as defaults) keep its
multi-process runs apart from everything else, and nothing may be left in /dev/shm.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import shutil
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[2]

#: The checkout's folders a page's scratch directory links to.
INPUTS = ("topologies", "scenarios", "sweeps", "examples", "python", "docs", "assets", "policies")
#: The binaries the workspace builds (target/release/<name>).
BINARIES = ("supervisor", "agent", "shoal-host")
#: The languages a block may have, and what happens to it.
LANGUAGES = ("sh", "python", "rust", "toml", "json", "json5", "yaml", "text")
#: The longest a shell block may take, s.
SH_TIMEOUT_S = 900

FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})(?P<info>.*)$")


class DocsError(AssertionError):
    """A block that failed, named by page and line."""


@dataclass
class Block:
    """One fenced block: where it is, its language, its tags and its text."""

    page: Path
    line: int
    lang: str
    tags: Dict[str, str] = field(default_factory=dict)
    text: str = ""

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT) if self.page.is_relative_to(ROOT) else self.page}:{self.line}"


def parse_info(info: str, where: str) -> tuple[str, Dict[str, str]]:
    """`LANG [ci] [features=a,b] [file=PATH] [kind=K] [topology=G] [no-run: REASON]`."""
    info = info.strip()
    tags: Dict[str, str] = {}
    if "no-run:" in info:
        info, reason = info.split("no-run:", 1)
        if not reason.strip():
            raise DocsError(f"{where}: `no-run:` needs a reason")
        tags["no-run"] = reason.strip()
    words = info.split()
    if not words:
        raise DocsError(f"{where}: a block without a language (give sh, python, toml, text, …)")
    lang = words[0]
    if lang not in LANGUAGES:
        raise DocsError(f"{where}: unknown block language {lang!r} (one of {', '.join(LANGUAGES)})")
    for w in words[1:]:
        key, _, value = w.partition("=")
        if key not in ("ci", "features", "file", "kind", "topology"):
            raise DocsError(f"{where}: unknown tag {w!r}")
        tags[key] = value
    return lang, tags


def blocks(page: Path) -> List[Block]:
    """The fenced blocks of `page`, their indentation (inside list items) removed."""
    out: List[Block] = []
    lines = page.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence = len(m["indent"]), m["fence"]
        lang, tags = parse_info(m["info"], f"{page}:{i + 1}")
        body: List[str] = []
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            body.append(lines[j][indent:] if lines[j][:indent].strip() == "" else lines[j])
            j += 1
        if j == len(lines):
            raise DocsError(f"{page}:{i + 1}: the block is never closed")
        out.append(Block(page, i + 1, lang, tags, "\n".join(body) + "\n"))
        i = j + 1
    return out


def build_features(supervisor: Path) -> set[str]:
    """The Cargo features of this build, from `supervisor --version`."""
    text = subprocess.run([str(supervisor), "--version"], capture_output=True, text=True, check=True).stdout
    m = re.search(r"features: ([^;)]*)", text)
    if not m:
        raise DocsError(f"`supervisor --version` names no features: {text!r}")
    return {f.strip() for f in m[1].split(",") if f.strip() and f.strip() != "none"}


PATH_TOKEN = re.compile(r"(?<![\w/.-])((?:topologies|scenarios|sweeps|examples|docs|python)/[\w./*-]+)")
BINARY_TOKEN = re.compile(r"target/release/([\w-]+)")


def check_as_text(b: Block) -> None:
    """A shell block not run here: its syntax, the repository files and binaries it names."""
    syntax = subprocess.run(["bash", "-n"], input=b.text, capture_output=True, text=True)
    if syntax.returncode != 0:
        raise DocsError(f"{b.where}: not valid shell: {syntax.stderr.strip()}")
    for name in BINARY_TOKEN.findall(b.text):
        if name not in BINARIES:
            raise DocsError(f"{b.where}: target/release/{name} is no binary of the build ({', '.join(BINARIES)})")
    for path in PATH_TOKEN.findall(b.text):
        path = path.rstrip(".")
        if "*" in path:
            if not list(ROOT.glob(path)):
                raise DocsError(f"{b.where}: {path} matches nothing in the repository")
        elif not (ROOT / path).exists():
            raise DocsError(f"{b.where}: {path} does not exist in the repository")


@dataclass
class Page:
    """One page's run: its scratch directory, environment, namespace and report."""

    page: Path
    scratch: Path
    supervisor: Path
    features: set[str]
    require_features: bool = False
    namespace: dict = field(default_factory=dict)
    not_run: List[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.scratch.mkdir(parents=True, exist_ok=True)
        for name in INPUTS:
            link = self.scratch / name
            if not link.exists():
                link.symlink_to(ROOT / name)
        (self.scratch / "target").mkdir(exist_ok=True)
        release = self.scratch / "target" / "release"
        if not release.exists():
            release.symlink_to(self.supervisor.parent)
        stem = re.sub(r"\W", "_", self.page.stem.lower())[:12]
        self.prefix = f"sd_{stem}_{os.getpid()}_"
        # Short: the root and the prefix share iceoryx2's 72 bytes of socket path.
        self.iox_root = Path(tempfile.mkdtemp(prefix="sd-", dir="/tmp"))
        self.env = dict(os.environ)
        self.env.update(SHOAL_IOX_PREFIX=self.prefix, SHOAL_IOX_ROOT=str(self.iox_root / "iox"))

    def missing_features(self, b: Block) -> List[str]:
        wanted = [f for f in b.tags.get("features", "").split(",") if f]
        return [f for f in wanted if f not in self.features]

    def run(self, b: Block) -> None:
        missing = self.missing_features(b)
        if missing and "no-run" not in b.tags:
            message = (
                f"NOT RUN: {b.where} needs the feature(s) {', '.join(missing)}, which this build lacks; "
                "the test of every feature runs it (.ci/run)"
            )
            if self.require_features:
                raise DocsError(message)
            print(message, file=sys.stderr)
            self.not_run.append(message)
            return
        getattr(self, f"run_{b.lang.replace('5', '')}")(b)

    def run_sh(self, b: Block) -> None:
        if "no-run" in b.tags:
            check_as_text(b)
            return
        text = b.text
        if "ci" in b.tags:
            # The README's two commands, which .ci/run runs as its first steps: here only
            # what they run of this build (the paper run), not the build or the tests.
            check_as_text(b)
            parts = [p.strip() for line in b.text.splitlines() for p in line.split("&&")]
            text = "\n".join(p for p in parts if p.startswith("target/release/"))
            if not text:
                return
        try:
            p = subprocess.run(
                ["bash", "-euo", "pipefail", "-c", text],
                cwd=self.scratch,
                env=self.env,
                capture_output=True,
                text=True,
                timeout=SH_TIMEOUT_S,
            )
        except subprocess.TimeoutExpired as e:
            raise DocsError(f"{b.where}: still running after {SH_TIMEOUT_S} s:\n{b.text}") from e
        if p.returncode != 0:
            raise DocsError(
                f"{b.where}: exit status {p.returncode}:\n{text}\n--- stdout\n{p.stdout[-4000:]}\n--- stderr\n{p.stderr[-4000:]}"
            )

    def run_python(self, b: Block) -> None:
        code = compile(b.text, b.where, "exec")
        if "no-run" in b.tags:
            return
        here, environ = os.getcwd(), dict(os.environ)
        os.chdir(self.scratch)
        os.environ.update({k: self.env[k] for k in ("SHOAL_IOX_PREFIX", "SHOAL_IOX_ROOT")})
        try:
            exec(code, self.namespace)
        except Exception as e:  # noqa: BLE001 - any failure of the example is the test's failure
            raise DocsError(f"{b.where}: {type(e).__name__}: {e}\n{b.text}") from e
        finally:
            os.chdir(here)
            os.environ.clear()
            os.environ.update(environ)

    def run_toml(self, b: Block) -> None:
        try:
            tomllib.loads(b.text)
        except tomllib.TOMLDecodeError as e:
            raise DocsError(f"{b.where}: not TOML: {e}") from e
        path: Optional[Path] = None
        if "file" in b.tags:
            path = self.scratch / b.tags["file"]
            if path.is_symlink() or (path.exists() and path.resolve().is_relative_to(ROOT)):
                # A page shows a file of the repository: it must be that file, as it is.
                if path.read_text() != b.text:
                    raise DocsError(f"{b.where}: differs from {b.tags['file']} in the repository")
            else:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(b.text)
        kind = b.tags.get("kind")
        if kind is None:
            return
        if path is None:
            path = self.scratch / f"block-{b.line}.toml"
            path.write_text(b.text)
        self.check_kind(b, kind, path)

    def check_kind(self, b: Block, kind: str, path: Path) -> None:
        topology = b.tags.get("topology", "ring:5")
        if kind == "sweep":
            cmd = [str(self.supervisor), "sweep", str(path), "--list"]
        elif kind == "scenario":
            cmd = [str(self.supervisor), "--scenario", str(path), "--topology", topology, "--in-process",
                   "--duration-s", "0.2", "--out", str(self.scratch / f"check-{b.line}"), "--quiet"]
        elif kind == "topology":
            cmd = [str(self.supervisor), "--topology", str(path), "--in-process", "--duration-s", "0.2",
                   "--out", str(self.scratch / f"check-{b.line}"), "--quiet"]
        elif kind == "hosts":
            data = tomllib.loads(b.text)
            hosts = data.get("hosts")
            if not isinstance(hosts, list) or not all({"name", "endpoint"} <= set(h) for h in hosts):
                raise DocsError(f"{b.where}: a hosts file is [[hosts]] tables with name and endpoint")
            return
        else:
            raise DocsError(f"{b.where}: unknown kind {kind!r} (scenario, sweep, topology, hosts)")
        p = subprocess.run(cmd, cwd=self.scratch, env=self.env, capture_output=True, text=True)
        if p.returncode != 0:
            raise DocsError(f"{b.where}: not a valid {kind} file: {p.stderr.strip()}")

    def run_json(self, b: Block) -> None:
        if b.lang == "json":
            try:
                json.loads(b.text)
            except json.JSONDecodeError as e:
                raise DocsError(f"{b.where}: not JSON: {e}") from e

    def run_yaml(self, b: Block) -> None:
        pass

    def run_text(self, b: Block) -> None:
        pass

    def run_rust(self, b: Block) -> None:
        if "no-run" in b.tags:
            # A fragment of a file of the repository, which the tests build: each of its
            # paragraphs must be in that file as written.
            src = b.tags.get("file")
            if src is None:
                raise DocsError(f"{b.where}: a `rust no-run` block names the file it shows (file=PATH)")
            text = (ROOT / src).read_text()
            for para in b.text.split("\n\n"):
                if para.strip() and para.strip("\n") not in text:
                    first = para.strip().splitlines()[0]
                    raise DocsError(f"{b.where}: not in {src} as written: {first!r}")
            return
        # Run by `cargo test --doc`: the page must be one of src/lib.rs's doctest pages.
        rel = b.page.relative_to(ROOT).as_posix() if b.page.is_relative_to(ROOT) else str(b.page)
        if f'"../{rel}"' not in (ROOT / "src" / "lib.rs").read_text():
            raise DocsError(f"{b.where}: a Rust block on a page that src/lib.rs does not include as doctests")


def pages() -> List[Path]:
    """README.md and every page of docs/."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def needs_a_feature(page: Path) -> bool:
    """Whether a block of `page` is tagged `features=…` (the pages the test of every feature
    runs again: `pytest -m features`)."""
    return any("features" in b.tags for b in blocks(page))


def shm_left(prefix: str) -> List[str]:
    return sorted(n for n in os.listdir("/dev/shm") if prefix in n)


def run_page(page: Path, scratch: Path, supervisor: Path, features: set[str], require_features: bool) -> Page:
    """Runs or checks every block of `page` in order; raises DocsError naming the first that fails."""
    p = Page(page, scratch, supervisor, features, require_features)
    try:
        for b in blocks(page):
            p.run(b)
    finally:
        shutil.rmtree(p.iox_root, ignore_errors=True)
        left = shm_left(p.prefix)
        if left:
            raise DocsError(f"{page}: left in /dev/shm: {left}")
    return p


def ci_blocks() -> List[Block]:
    """The README's blocks tagged `ci`: the two commands, which .ci/run runs."""
    return [b for b in blocks(ROOT / "README.md") if "ci" in b.tags]


def shell_words(text: str) -> List[str]:
    return shlex.split(text, comments=True)
