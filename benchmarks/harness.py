"""Machine-readable results of a benchmark study, and the regression check against the records.

    python benchmarks/run.py NAME [NAME ...] [-- ARGS]     # run studies: NAME.md + NAME.json in out/benchmarks/
    python benchmarks/run.py --record NAME [-- ARGS]       # the same into the committed benchmarks/results/
    python benchmarks/run.py --check NAME [NAME ...] [--margin 0.25] [--repeat 2] [-- ARGS]

A study calls ``record(name, ratios=..., values=..., markdown=...)`` once, at its end: it writes
``NAME.md`` (the study's table) and ``NAME.json`` beside it, in the study's results folder
(machine.results_dir). The JSON holds the study's name, its command line and arguments, the date
(UTC), the machine (machine.machine()), its ``ratios`` and its other measured ``values``.

Ratios are dimensionless speed ratios measured in the same run (so that the machine's load
largely cancels), oriented so that larger is better: the time of a reference path over the time of
the path under test (an independent solver, the exact variant, numpy against the project's kernel).

``--check NAME`` reruns the study with the arguments of its committed record
``benchmarks/results/NAME.json`` (or ``-- ARGS``), into a scratch folder, and compares each ratio:
one that fell by more than the margin (default 25 %: new < 0.75 x recorded) regresses, as does one
the record has and the rerun, with the record's arguments, no longer measures. It prints a table and
exits 1 on a regression, 2 when a study has no record, 0 otherwise. The margin: on this 2-core
container shared with other work, the same-run ratios of newton and recovery_fe moved by up to
about 20 % between runs (gnn_output_solver's by up to 50 %; benchmarks/README.md), so 25 % is just
outside that noise while a kernel made 1.5x slower on the timed path (a third less ratio) still
fails; ``--repeat N`` keeps the best of N reruns per ratio, for the noisier studies.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import OUT_ENV, RECORD_ENV, RECORDS, machine, results_dir

HERE = Path(__file__).resolve().parent
MARGIN = 0.25
SCHEMA = 1


def parser(doc):
    """The argument parser of a study: its description the first line of the script's docstring, the
    rest of the docstring (the study's commands and what it measures) after the options in --help."""
    head, _, rest = doc.strip().partition("\n")
    return argparse.ArgumentParser(description=head, epilog=rest.strip() or None,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)


def command(study, argv=None):
    """The command line of a study run, ``python benchmarks/bench_STUDY.py ARGS`` (default ``sys.argv[1:]``)."""
    args = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--record"]
    return shlex.join(["python", f"benchmarks/bench_{study}.py", *args])


def record(name, ratios=None, values=None, markdown=None, results=None, argv=None, study=None, md=None):
    """Write NAME.md (``markdown``, if given) and NAME.json into ``results`` (the study's folder).

    ``ratios``: {label: speed ratio, larger is better}; ``values``: other measured numbers
    (JSON-serialisable); ``argv``: the study's arguments (default ``sys.argv[1:]``, --record removed);
    ``study``: the script bench_STUDY.py when NAME is one of its several records (default NAME, e.g.
    ``backends_cpu`` of ``backends``); ``md``: the Markdown's file name when not NAME.md (a study that
    writes one section of a shared table). Returns the JSON path.
    """
    results = Path(results) if results is not None else results_dir([])
    results.mkdir(parents=True, exist_ok=True)
    args = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--record"]
    study = study or name
    payload = {
        "schema": SCHEMA,
        "study": study,
        **({"record": name} if name != study else {}),
        "command": command(study, args),
        "args": args,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": machine(),
        "ratios": {str(k): float(v) for k, v in (ratios or {}).items()},
        "values": values or {},
    }
    texts = {}
    if markdown is not None:
        md = md or f"{name}.md"
        texts[results / md] = markdown if markdown.endswith("\n") else markdown + "\n"
        payload["markdown"] = md
    path = results / f"{name}.json"
    texts[path] = json.dumps(payload, indent=1, default=_plain) + "\n"
    _write(texts)
    print(f"wrote {path}", flush=True)
    return path


def _plain(v):
    """numpy scalars and arrays as JSON numbers and lists; sets as lists; paths and other objects as text."""
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, (set, frozenset)):
        return sorted(v, key=str)
    return str(v)


def _write(texts):
    """Write {path: text} (files of one folder) together through continuum.files.atomic_path: the
    Markdown and the JSON of a record are both the new ones or both the old ones."""
    from continuum.files import atomic_path

    paths = list(texts)
    size = sum(len(t.encode()) for t in texts.values())
    with atomic_path(*paths, size=size) as tmps:
        for tmp, p in zip(tmps if len(paths) > 1 else (tmps,), paths):
            Path(tmp).write_text(texts[p])


def smallest(name, scripts=HERE):
    """The study's smallest arguments: its module-level ``SMALLEST`` list, read without running it."""
    import ast

    tree = ast.parse((Path(scripts) / f"bench_{name}.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "SMALLEST" for t in node.targets):
            return [str(a) for a in ast.literal_eval(node.value)]
    return None


def run_study(name, args, out, scripts=HERE, python=None, record=None):
    """Run bench_NAME.py with ``args`` writing into ``out``; the JSON it recorded (None if it failed).

    ``python``: the command that runs a script (default [sys.executable]); tests pass a launcher
    that replaces a kernel before the study imports it. ``record``: the JSON's name when not NAME.
    """
    env = {k: v for k, v in os.environ.items() if k != RECORD_ENV}
    env[OUT_ENV] = str(out)
    cmd = [*(python or [sys.executable]), str(Path(scripts) / f"bench_{name}.py"), *args]
    rc = subprocess.call(cmd, env=env, cwd=HERE.parent)
    path = Path(out) / f"{record or name}.json"
    if rc or not path.exists():
        print(f"benchmarks: {name}: the study failed (exit {rc}) or wrote no {path.name}", file=sys.stderr)
        return None
    return json.loads(path.read_text())


def compare(recorded, runs, margin=MARGIN, same_args=True):
    """Rows (ratio, recorded, now, change, status) and whether any regressed.

    ``runs``: the reruns' JSON; a ratio's 'now' is its best over them.
    """
    rows, bad = [], False
    now_all = {}
    for run in runs:
        for k, v in run["ratios"].items():
            now_all[k] = max(v, now_all.get(k, float("-inf")))
    for k, old in recorded["ratios"].items():
        now = now_all.get(k)
        if now is None:
            status = "MISSING" if same_args else "not measured"
            bad |= same_args
            rows.append((k, old, None, None, status))
            continue
        change = now / old - 1.0 if old else 0.0
        regressed = not now >= (1.0 - margin) * old  # NaN now counts as a regression
        bad |= regressed
        rows.append((k, old, now, change, "REGRESSED" if regressed else "ok"))
    for k in now_all.keys() - recorded["ratios"].keys():
        rows.append((k, None, now_all[k], None, "new"))
    return rows, bad


def table(name, rows, margin):
    f = lambda v: "-" if v is None else f"{v:.3g}"  # noqa: E731
    lines = [f"{name}: ratios against benchmarks/results/{name}.json (regressed: fell by more than {margin:.0%})",
             "| ratio | recorded | now | change | status |", "|---|---|---|---|---|"]
    for k, old, now, change, status in rows:
        lines.append(f"| {k} | {f(old)} | {f(now)} | {'-' if change is None else f'{change:+.0%}'} | {status} |")
    return "\n".join(lines)


def records_of(name, records=RECORDS):
    """The committed records of study NAME: NAME.json and every other JSON whose "study" is NAME
    (backends_cpu.json of backends), those with ratios first; [(path, record)]."""
    found = []
    for path in sorted(Path(records).glob("*.json")):
        try:
            got = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(got, dict) and got.get("study") == name and "ratios" in got:
            found.append((path, got))
    return sorted(found, key=lambda pr: (not pr[1]["ratios"], pr[0].stem != name))


def check(names, margin=MARGIN, repeat=1, args=None, records=RECORDS, scripts=HERE, python=None):
    """Rerun each study and compare its ratios with its records; exit status 0, 1 (regressed), 2 (no record)."""
    worst = 0
    for name in names:
        found = [(p, r) for p, r in records_of(name, records) if r["ratios"]]
        if not found:
            path = Path(records) / f"{name}.json"
            what = "no record with ratios" if records_of(name, records) else "no record"
            print(f"benchmarks/run.py: error: {what} {path}; make one with "
                  f"`python benchmarks/run.py --record {name}`", file=sys.stderr)
            worst = max(worst, 2)
            continue
        for path, recorded in found:
            worst = max(worst, _check_one(name, path.stem, recorded, margin, repeat, args, scripts, python))
    return worst


def _check_one(name, stem, recorded, margin, repeat, args, scripts, python):
    use = recorded["args"] if args is None else list(args)
    runs = []
    with tempfile.TemporaryDirectory(prefix=f"bench-check-{name}-") as out:
        for _ in range(repeat):
            got = run_study(name, use, out, scripts=scripts, python=python, record=stem)
            if got is None:
                return 1
            runs.append(got)
    rows, bad = compare(recorded, runs, margin, same_args=use == recorded["args"])
    print(table(stem, rows, margin))
    print(f"{stem}: {'REGRESSED' if bad else 'ok'} (recorded {recorded['date']} on {recorded['machine']}; "
          f"now {runs[-1]['machine']}; best of {repeat} run(s) of `{command(name, use)}`)", flush=True)
    return 1 if bad else 0
