"""A stage's defaults come from its SCHEMA once (issue 31: `opts.get(key, default)` restated them)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _restated(path):
    """`opts.get("key", default)` calls of a file: (line, key)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
                and isinstance(node.func.value, ast.Name) and node.func.value.id == "opts" and len(node.args) == 2
                and isinstance(node.args[0], ast.Constant)):
            out.append((node.lineno, node.args[0].value))
    return out


def test_no_stage_restates_a_default():
    found = {p.name: _restated(p) for p in sorted((ROOT / "suspflow" / "stages").glob("*.py"))}
    assert {k: v for k, v in found.items() if v} == {}


def test_with_defaults_fills_from_the_schema_and_leaves_given_keys():
    from suspflow.schema import with_defaults
    from suspflow.stages import recover

    full = with_defaults(recover.SCHEMA, {"mesh": [8, 4]}, recover.CLOSURE_FLAGS)
    assert full["mesh"] == [8, 4] and full["method"] == "fe" and full["order"] == 2 and full["C"] == 0.1
    assert all(full[k] is None for k in recover.CLOSURE_FLAGS)          # not given: a named model's, else default
    assert set(full) == set(recover.SCHEMA)


def test_partial_options_cost_what_the_scene_defaults_cost():
    from suspflow.schema import with_defaults
    from suspflow.stages import learn, recover

    scene = with_defaults(recover.SCHEMA, {})
    assert recover.memory_estimate({}) == recover.memory_estimate(scene)
    assert recover.memory_estimate({"method": "gnn"}) == recover.memory_estimate(dict(scene, method="gnn"))
    assert learn.memory_estimate({}) == learn.memory_estimate(with_defaults(learn.SCHEMA, {}))


def test_one_wording_of_what_is_allowed():
    """Scene keys and engine settings say what is allowed in one function (continuum.settings.allowed;
    scene keys quote their choices as TOML does)."""
    from continuum.recovery import RecoverySettings
    from continuum.settings import allowed, spec
    from suspflow.schema import fmt, key_of

    for md in spec(RecoverySettings).values():
        assert key_of(md).allowed() == allowed(md, show=fmt)
    hind = next(m for m in spec(RecoverySettings).values() if m["choices"])
    assert allowed(hind) == "one of " + ", ".join(hind["choices"])
    assert key_of(hind).allowed() == "one of " + ", ".join(f'"{c}"' for c in hind["choices"])


def test_a_key_given_as_none_means_its_default_as_a_flag_not_given_does():
    """memory_estimate({"mesh": None}) raised TypeError after with_defaults kept the None."""
    from suspflow.schema import with_defaults
    from suspflow.stages import flux, learn, recover

    assert recover.memory_estimate({"mesh": None, "order": None}) == recover.memory_estimate({})
    assert recover.memory_estimate({"method": "gnn", "width0": None}) == recover.memory_estimate({"method": "gnn"})
    assert learn.memory_estimate({"width": None, "depth": None, "n_y": None, "batch": None, "dtype": None}) == \
        learn.memory_estimate({})
    full = with_defaults(recover.SCHEMA, {"alpha": None, "method": None}, recover.CLOSURE_FLAGS)
    assert full["alpha"] is None and full["method"] == "fe"          # unset keys stay unset
    assert all(with_defaults(flux.SCHEMA, {k: None})[k] is None       # None is the default itself here
               for k, key in flux.SCHEMA.items() if key.default is None and not key.required)
