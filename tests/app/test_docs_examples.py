"""Every example in README.md and docs/*.md runs, in a fresh shell, as written or by a visible rule.

What counts as an example: every fenced block (```bash/sh/shell/console, ```python, ```toml, and an
unlabelled block whose first line is a command; other unlabelled blocks are text and must hold no
command line) and every inline code span that is a command (`suspflow SUB ...`, `python ...`,
`pytest ...`, `bash ....sh`, `pip install ...`, also behind `.venv/bin/`). Every one gets a rule
(RULES below); an example no rule takes fails ``test_every_example_has_a_rule``, so none is skipped.

Where they run: each document gets its own working directory W, a temporary copy of the repository
without its packages (particles/, continuum/, inverse/, suspflow/: the code is the installed
environment's, as for a user) and without build outputs, so `cases/...`, `tests/...` and
`benchmarks/...` are reachable as written and every output (out/...) lands in W. W/.venv is a link
to the running interpreter's environment (in CI .ci-venv), so `.venv/bin/suspflow` and
`. .venv/bin/activate` work as written, and every shell gets that environment's bin folder first on
PATH (what an activated shell has). Each fenced block is one fresh `bash --noprofile --norc` (its
lines share that shell, as they would when pasted), each inline command one more; a document's
examples run in document order, so a later one may use an earlier one's output (the GNN snippet
loads what the README's `suspflow recover ... --method gnn` wrote). The source tree is checked to be
unchanged afterwards.

Rules, per command (commands chained with && are taken one at a time):
- setup: `python3 -m venv .venv` and `pip install ...` are the test's own environment and are not
  run; a `torch==V` they name must be pyproject's pin and an extra (`'.[test]'`) must exist there.
- `suspflow SUB ...` in a fenced block, without placeholders (SCENE, IN.h5, [--flag N], a|b, ...),
  runs as written, except the long ones: `run` of a scene not in FAST_SCENES, `simulate`,
  `ensemble`, `learn` and `calibrate` become `suspflow check SCENE` when they name a scene in
  cases/, else `suspflow SUB --help`. Inline commands and commands with placeholders are mapped the
  same way (check of a named scene, else `--help`). Every flag a mapped command shows must appear in
  `suspflow SUB --help`.
- `python -m MODULE ARGS` becomes `python -m MODULE --help` (so `--make-table` or `--write-readme`
  never rewrites the source tree), its flags in that help.
- `python benchmarks/run.py NAMES`: every NAME is a benchmarks/bench_NAME.py; `python
  benchmarks/bench_X.py ARGS`: the script exists and defines every flag shown (its add_argument
  calls); the slow tier also runs `python benchmarks/bench_X.py --help` for the argparse ones.
- `pytest ARGS` becomes `pytest --collect-only -q -p no:cacheprovider ARGS` (slow tier: a whole
  collection imports every test module): the paths and markers shown select at least one test.
- `bash benchmarks/gpu_check.sh` runs with the GPU hidden (CUDA_VISIBLE_DEVICES empty) and must
  refuse at once: one line, exit status 2, nothing written; `--fetch` (network) is checked with
  `bash -n` only.
- `. .venv/bin/activate` runs as written.
- ```console blocks: every `$ ` line runs and its output must equal the lines below it.
- ```python blocks run as files in W; ```toml blocks whose first line is `# NAME.toml` are written to
  W/NAME.toml for the examples after them, other toml blocks are scenes that `suspflow check` passes.
The default tier runs everything but the slow-tier parts; ``test_doc_examples_slow`` runs those.
"""

import ast
import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ["README.md"] + sorted(f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md"))
BIN = Path(sys.executable).parent
PACKAGES = {"particles", "continuum", "inverse", "suspflow"}
IGNORED = {".git", ".venv", ".ci-venv", "out", "build", ".pytest_cache", "__pycache__", ".device_wheels"}
SUBCOMMANDS = ("run", "check", "forward", "simulate", "ensemble", "recover", "flux", "calibrate", "learn",
               "predict", "import", "export", "plot")
#: scenes whose `suspflow run` takes seconds: run as written
FAST_SCENES = {"cases/quickstart.toml"}
LONG = {"simulate", "ensemble", "learn", "calibrate"}
SCENE_SUBCOMMANDS = {"run", "check", "forward", "simulate", "ensemble"}
COMMAND = re.compile(r"^(\$ )?(\.venv/bin/)?(suspflow (%s)\b|python3? (-m \S+|\S+\.py)|pytest\b|bash \S+\.sh|pip3? install"
                     r"|\. \.venv/bin/activate)" % "|".join(SUBCOMMANDS))
UPPER = re.compile(r"^[A-Z][A-Z0-9_]*(\.[A-Za-z0-9]+)?$")
TIMEOUT = 300


@dataclass
class Example:
    doc: str
    line: int
    kind: str                      # shell, console, python, toml, inline
    text: str
    expected: list = field(default_factory=list)   # console: output lines per command


@dataclass
class Step:
    """What the test does for one command: run ``cmd`` (or nothing: static), expecting ``expect``."""
    rule: str
    cmd: str | None = None
    tier: str = "default"
    expect: str = "ok"            # ok, refusal
    flags: tuple = ()
    help_of: str | None = None    # the command whose --help must list ``flags``
    static: object = None         # a callable raising AssertionError


def extract(doc):
    """The examples of one document, in document order."""
    text = (ROOT / doc).read_text()
    lines = text.split("\n")
    out, prose, i = [], [], 0
    while i < len(lines):
        m = re.match(r"^```(\w*)\s*$", lines[i])
        if not m:
            prose.append((i + 1, lines[i]))
            i += 1
            continue
        lang, start, body = m.group(1), i + 1, []
        i += 1
        while not lines[i].startswith("```"):
            body.append(lines[i])
            i += 1
        i += 1
        out.append(_block(doc, start, lang, body))
        prose.append((start, ""))
    joined = "\n".join(t for _, t in prose)
    starts = [n for n, _ in prose]
    offsets, pos = [], 0
    for _, t in prose:
        offsets.append(pos)
        pos += len(t) + 1
    for m in re.finditer(r"`([^`]+)`", joined):
        span = " ".join(m.group(1).split())
        if COMMAND.match(span):
            k = max(j for j, o in enumerate(offsets) if o <= m.start())
            out.append(Example(doc, starts[k], "inline", span))
    return sorted((e for e in out if e is not None), key=lambda e: e.line)


def _block(doc, start, lang, body):
    text = "\n".join(body)
    first = next((b for b in body if b.strip() and not b.startswith("#")), "")
    if lang == "console":
        ex = Example(doc, start, "console", "")
        cmds = []
        for b in body:
            if b.startswith("$ "):
                cmds.append(b[2:])
                ex.expected.append([])
            elif cmds:
                ex.expected[-1].append(b)
        ex.text = "\n".join(cmds)
        return ex
    if lang in ("bash", "sh", "shell"):
        return Example(doc, start, "shell", text)
    if lang in ("python", "toml"):
        return Example(doc, start, lang, text)
    assert lang == "", f"{doc}:{start}: unknown code block language {lang!r}"
    if COMMAND.match(first.strip()):
        return Example(doc, start, "shell", text)
    for b in body:
        assert not COMMAND.match(b.strip()), f"{doc}:{start}: a command line in a text block: {b!r}"
    return None


def logical_lines(text):
    """Command lines of a shell block: comments dropped, indented lines joined to the line above."""
    out = []
    for raw in text.split("\n"):
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        if raw[0].isspace() and out:
            out[-1] += " " + raw.strip()
        else:
            out.append(raw.strip())
    return out


def _tokens(cmd):
    cmd = re.sub(r"\s+#.*$", "", cmd)
    try:
        return shlex.split(cmd)
    except ValueError:
        return cmd.split()


def _placeholders(tokens):
    return any(UPPER.match(t.strip("[]")) or "|" in t or "..." in t or t.startswith("[-") for t in tokens)


def _flags(tokens):
    flags = []
    for t in tokens:
        m = re.match(r"^\[?--\[no-\]([\w-]+)", t)
        if m:
            flags += [f"--{m.group(1)}", f"--no-{m.group(1)}"]
            continue
        n = t.strip("[]()")
        if re.match(r"^--?[A-Za-z][\w-]*", n):
            flags.append(n.split("=")[0].rstrip(",]"))
    return tuple(flags)


def _pyproject():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _check_pip(tokens):
    def check():
        pins = [d for d in _pyproject()["dependencies"] if d.startswith("torch")]
        for t in tokens:
            if t.startswith("torch=="):
                assert [t] == pins, f"the docs install {t}, pyproject pins {pins}"
            m = re.match(r"^\.\[(\w+)\]$", t)
            if m:
                assert m.group(1) in _pyproject()["optional-dependencies"], f"no extra {m.group(1)!r}"
    return check


def _check_bench(tokens):
    def check():
        script = ROOT / tokens[1]
        assert script.is_file(), f"no {tokens[1]}"
        if script.name == "run.py":
            for name in tokens[2:]:
                if not name.startswith("-"):
                    assert (ROOT / "benchmarks" / f"bench_{name}.py").is_file(), f"no benchmark {name!r}"
            return
        defined = {a.value for n in ast.walk(ast.parse(script.read_text()))
                   if isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "add_argument"
                   for a in n.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
        if "results_dir(" in script.read_text():
            defined.add("--record")   # machine.results_dir takes it out of argv: into benchmarks/results/
        for f in _flags(tokens[2:]):
            assert f in defined, f"{tokens[1]} defines no {f} (it has {sorted(defined)})"
    return check


def steps(cmd, fenced):
    """The steps of one command line (segments joined by &&)."""
    out = []
    for seg in [s.strip() for s in re.sub(r"\s+#.*$", "", cmd).split("&&")]:
        out.append(step(seg, fenced))
    return out


def step(seg, fenced):
    tokens = _tokens(seg)
    if tokens and tokens[0].startswith(".venv/bin/"):
        tokens[0] = tokens[0][len(".venv/bin/"):]
    head = tokens[0] if tokens else ""
    if tokens[:3] == ["python3", "-m", "venv"]:
        return Step("setup: the test's environment is W/.venv")
    if head in ("pip", "pip3") and tokens[1:2] == ["install"]:
        return Step("setup: pip install is the test's environment; pins checked", static=_check_pip(tokens))
    if seg in (". .venv/bin/activate", "source .venv/bin/activate"):
        return Step("as written", seg)
    if head == "suspflow":
        sub = tokens[1]
        scene = next((t for t in tokens[2:] if t.endswith(".toml") and t.startswith("cases/")), None)
        concrete = fenced and not _placeholders(tokens)
        long = sub in LONG or (sub == "run" and scene not in FAST_SCENES)
        if concrete and not long:
            return Step("as written", seg)
        if scene and sub in SCENE_SUBCOMMANDS:
            return Step("long or synopsis: check of its scene", f"suspflow check {scene}",
                        flags=_flags(tokens[2:]), help_of=f"suspflow {sub}")
        return Step("long or synopsis: --help", None, flags=_flags(tokens[2:]), help_of=f"suspflow {sub}")
    if head in ("python", "python3") and tokens[1:2] == ["-m"]:
        return Step("module: --help", None, flags=_flags(tokens[3:]), help_of=f"python -m {tokens[2]}")
    if head in ("python", "python3") and tokens[1].startswith("benchmarks/"):
        script = ROOT / tokens[1]
        slow = script.name != "run.py" and "ArgumentParser" in script.read_text() if script.is_file() else False
        return Step("benchmark: flags checked; slow tier runs --help",
                    f"python {tokens[1]} --help" if slow else None, tier="slow",
                    flags=_flags(tokens[2:]) if slow else (), static=_check_bench(tokens))
    if head == "pytest":
        return Step("pytest: --collect-only", "pytest --collect-only -q -p no:cacheprovider " + shlex.join(tokens[1:]),
                    tier="slow")
    if head == "bash" and tokens[1:2] == ["benchmarks/gpu_check.sh"]:
        if "--fetch" in tokens:
            return Step("gpu_check --fetch: syntax only (network)", "bash -n benchmarks/gpu_check.sh")
        return Step("gpu_check: GPU hidden, must refuse at once", "CUDA_VISIBLE_DEVICES= " + shlex.join(tokens),
                    expect="refusal")
    raise AssertionError(f"no rule for the example {seg!r}")


def all_examples():
    return [e for d in DOCS for e in extract(d)]


def test_every_example_has_a_rule():
    """Every command in the docs maps to a rule, and the docs' examples include the ones this issue names."""
    kinds = {}
    for e in all_examples():
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
        if e.kind in ("shell", "console", "inline"):
            for line in logical_lines(e.text):
                for s in steps(line, e.kind != "inline"):
                    assert s.rule
    assert kinds.get("python", 0) >= 3 and kinds.get("console", 0) >= 1 and kinds.get("inline", 0) >= 30, kinds


def test_readme_activates_before_its_first_bare_command():
    """A fresh shell finds no bare `suspflow`: the README activates the environment before it is used."""
    activated = False
    for e in extract("README.md"):
        if e.kind not in ("shell", "console"):
            continue
        for line in logical_lines(e.text):
            for seg in line.split("&&"):
                seg = seg.strip()
                if seg.startswith(". .venv/bin/activate"):
                    activated = True
                elif re.match(r"^(suspflow|python|pytest)\b", seg) and not seg.startswith("python3 -m venv"):
                    assert activated, f"README.md:{e.line}: {seg!r} before `. .venv/bin/activate`"
    assert activated


def test_the_mapping_rules():
    """The rules on commands the docs show."""
    s = step("suspflow ensemble SCENE -o DIR --members 4 [--scheduler ADDRESS]", True)
    assert s.cmd is None and s.help_of == "suspflow ensemble" and s.flags == ("-o", "--members", "--scheduler")
    s = step("suspflow simulate cases/small_mono_fcm.toml -o out/x [--steps N]", True)
    assert s.cmd == "suspflow check cases/small_mono_fcm.toml" and s.flags == ("-o", "--steps")
    assert step("suspflow run cases/quickstart.toml", True).cmd == "suspflow run cases/quickstart.toml"
    assert step("suspflow run cases/phi_only_mono.toml", True).cmd == "suspflow check cases/phi_only_mono.toml"
    assert step("suspflow forward cases/paper_mono.toml -o out/mono.h5", True).rule == "as written"
    assert step("suspflow forward cases/paper_mono.toml -o out/mono.h5", False).cmd.startswith("suspflow check")
    assert _flags(["[--[no-]symmetrize]"]) == ("--symmetrize", "--no-symmetrize")
    assert step("python -m particles.near_field.lubrication --make-table", False).help_of == "python -m particles.near_field.lubrication"
    assert step("pytest -m slow tests/continuum", False).tier == "slow"
    with pytest.raises(AssertionError, match="no rule"):
        step("make install", True)


# ------------------------------------------------------------------------------------------ running

def _snapshot():
    out = {}
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = [d for d in dirnames if d not in IGNORED and not d.endswith(".egg-info")
                       and not d.startswith("results-")]
        for f in filenames:
            st = os.stat(os.path.join(dirpath, f))
            out[os.path.join(dirpath, f)] = (st.st_size, st.st_mtime_ns)
    return out


def _workspace(tmp_path):
    w = tmp_path / "repo"

    def ignore(folder, names):
        top = Path(folder) == ROOT
        return [n for n in names if n in IGNORED or n.endswith((".egg-info", ".pyc")) or n.startswith("results-")
                or (top and n in PACKAGES)]
    shutil.copytree(ROOT, w, ignore=ignore, symlinks=True)
    if sys.prefix == sys.base_prefix:
        pytest.skip("the README's commands use a virtual environment (.venv); this interpreter is not in one")
    (w / ".venv").symlink_to(sys.prefix, target_is_directory=True)
    return w


def _env():
    env = dict(os.environ, MPLBACKEND="Agg")
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


def _shell(script, w):
    """Run ``script`` in a fresh bash in ``w``: (exit status, stdout + stderr)."""
    r = subprocess.run(["bash", "--noprofile", "--norc", "-c", script], cwd=w, env=_env(), capture_output=True,
                       text=True, timeout=TIMEOUT, stdin=subprocess.DEVNULL)
    return r.returncode, r.stdout + r.stderr


def _run_block(cmds, w):
    """Run commands in one fresh shell, each one's exit status and output captured: [(status, output)]."""
    log = w / ".doc_log"
    shutil.rmtree(log, ignore_errors=True)
    log.mkdir()
    script = "\n".join(f"{{ {c}\n}} > .doc_log/{k}.out 2>&1 < /dev/null; echo $? > .doc_log/{k}.rc"
                       for k, c in enumerate(cmds))
    code, text = _shell(script, w)
    assert code == 0, text
    return [(int((log / f"{k}.rc").read_text()), (log / f"{k}.out").read_text()) for k in range(len(cmds))]


_HELP = {}


def _help(cmd, w):
    if cmd not in _HELP:
        code, text = _shell(f"{cmd} --help", w)
        assert code == 0, f"`{cmd} --help` exited {code}: {text[-2000:]}"
        _HELP[cmd] = text
    return _HELP[cmd]


def _check_flags(s, w, where):
    """A mapped command's --help runs (the command exists) and lists every flag the example shows."""
    if s.help_of:
        text = _help(s.help_of, w)
        for f in s.flags:
            assert re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", text), \
                f"{where}: `{s.help_of} --help` has no {f}"


def _verify(s, status, output, w, where):
    if s.expect == "refusal":
        lines = output.strip().splitlines()
        assert status == 2 and len(lines) == 1 and lines[0].startswith("gpu_check.sh: error:"), \
            f"{where}: `{s.cmd}` did not refuse in one line: exit {status}\n{output[-2000:]}"
        assert not (w / "out" / "gpu_check").exists()
    else:
        assert status == 0, f"{where}: `{s.cmd}` ({s.rule}) exited {status}:\n{output[-3000:]}"


def run_document(doc, tmp_path, tier):
    w = _workspace(tmp_path)
    before = _snapshot()
    done = 0
    for e in extract(doc):
        where = f"{doc}:{e.line}"
        if e.kind == "toml":
            first = e.text.split("\n", 1)[0]
            m = re.match(r"^# ([\w.-]+\.toml)$", first)
            name = m.group(1) if m else f"_scene_{e.line}.toml"
            (w / name).write_text(e.text + "\n")
            if not m and tier == "default":
                code, text = _shell(f"suspflow check {name}", w)
                assert code == 0, f"{where}: the scene example fails its check: {text}"
                done += 1
            continue
        if e.kind == "python":
            if tier == "default":
                f = w / f"_example_{e.line}.py"
                f.write_text(e.text + "\n")
                code, text = _shell(f"python {f.name}", w)
                assert code == 0, f"{where}: the Python example fails:\n{text[-3000:]}"
                done += 1
            continue
        if e.kind == "console":
            if tier == "default":
                for cmd, want in zip(logical_lines(e.text), e.expected):
                    (s,) = steps(cmd, True)
                    ((status, output),) = _run_block([s.cmd], w)
                    assert output.strip().splitlines() == [x for x in want if x.strip()], \
                        f"{where}: `{cmd}` printed\n{output}\nnot\n" + "\n".join(want)
                    done += 1
            continue
        plan = [s for line in logical_lines(e.text) for s in steps(line, e.kind == "shell")]
        for s in plan:
            if tier == "default" and s.static:
                s.static()
            if s.tier == tier:
                _check_flags(s, w, where)
        todo = [s for s in plan if s.cmd and s.tier == tier]
        if todo:
            for s, (status, output) in zip(todo, _run_block([s.cmd for s in todo], w)):
                _verify(s, status, output, w, where)
                done += 1
    assert _snapshot() == before, "an example changed the source tree"
    return done


@pytest.mark.parametrize("doc", DOCS)
def test_doc_examples(doc, tmp_path):
    """The document's examples (the default tier) run in a fresh shell and succeed."""
    run_document(doc, tmp_path, "default")


@pytest.mark.slow
@pytest.mark.parametrize("doc", DOCS)
def test_doc_examples_slow(doc, tmp_path):
    """The slow tier: pytest collections and the benchmarks' --help."""
    run_document(doc, tmp_path, "slow")


# --------------------------------------------------------------------------------- benchmarks/gpu_check.sh

def _stub(folder, status):
    folder.mkdir()
    (folder / "nvidia-smi").write_text(f"#!/bin/sh\necho 'GPU 0: stub'\nexit {status}\n")
    (folder / "nvidia-smi").chmod(0o755)


@pytest.mark.parametrize("gpu", ["no nvidia-smi", "torch sees none"])
def test_gpu_check_refuses_at_once_without_a_gpu(tmp_path, gpu):
    """Without a GPU the check is one line on stderr, exit status 2, nothing written, in seconds
    (it used to run its three steps until their timeouts)."""
    stub = tmp_path / "bin"
    _stub(stub, 1 if gpu == "no nvidia-smi" else 0)
    env = dict(_env(), OUT=str(tmp_path / "out"), CUDA_VISIBLE_DEVICES="")
    env["PATH"] = f"{stub}{os.pathsep}{env['PATH']}"
    r = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh")], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1
    want = "no NVIDIA GPU on this machine" if gpu == "no nvidia-smi" else "sees no CUDA device"
    assert r.stderr.startswith("gpu_check.sh: error: ") and want in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()
    r = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--bogus"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "allowed:" in r.stderr
