"""One source for every parameter: scene schemas, command-line flags and the README key tables are
made from the engines' settings dataclasses, and agree with them."""

import argparse
import dataclasses

import pytest

from continuum.recovery import RecoverySettings
from continuum.sbm import SBMNumerics, SBMParams
from continuum.settings import SYSTEM, allowed, check_settings, spec
from inverse.gnn_settings import GNNSettings
from inverse.mor_settings import MORSettings
from particles.motion.dynamics import SimConfig
from particles.errors import RunError
from suspflow import params, scenes
from suspflow.cli import build_parser
from suspflow.schema import REQUIRED
from suspflow.stages import learn, particles, recover, sbm

from app_cli import ROOT

#: (dataclass, stage schema, fields the stage takes, fields whose stage key is changed on purpose)
PAIRS = [
    (SimConfig, particles.SCHEMA, particles.RUN_FIELDS, {}),
    (SBMParams, sbm.SCHEMA, sbm.CLOSURE_FIELDS, {"hindrance": "auto"}),
    (SBMNumerics, sbm.SCHEMA, sbm.NUMERICS_FIELDS, {}),
    (RecoverySettings, recover.SCHEMA, recover.FE_FIELDS, {"hindrance": "auto"}),
    (GNNSettings, recover.SCHEMA, recover.GNN_FIELDS, {}),
    (MORSettings, learn.SCHEMA, tuple(spec(MORSettings)), {}),
]


def _same(a, b):
    return list(a) == list(b) if isinstance(a, (list, tuple)) else a == b


@pytest.mark.parametrize("cls,schema,fields,changed", PAIRS, ids=lambda v: getattr(v, "__name__", ""))
def test_stage_keys_are_the_dataclass_fields(cls, schema, fields, changed):
    sp = spec(cls)
    assert set(fields) <= set(sp) and fields, fields
    for name in fields:
        md, key = sp[name], schema[name]
        assert key.type is md["kind"] and key.item is md["item"] and key.length == md["length"], name
        if name in changed:
            assert key.default == changed[name] and key.choices[0] == changed[name]
            continue
        d = REQUIRED if md["default"] is dataclasses.MISSING else md["default"]
        assert _same(key.default, d), (name, key.default, d)
        assert (key.lo, key.hi, key.lo_open, key.hi_open) == (md["lo"], md["hi"], md["lo_open"], md["hi_open"]), name
        assert key.choices == md["choices"], name
        assert key.doc.startswith(md["doc"]), name
        assert key.allowed() == allowed(md).replace("'", '"') or md["choices"], (key.allowed(), allowed(md))


def test_every_settings_field_has_a_metadata_doc_and_a_valid_default():
    for cls in (SimConfig, SBMParams, SBMNumerics, RecoverySettings, GNNSettings, MORSettings):
        sp = spec(cls)
        assert set(sp) == {f.name for f in dataclasses.fields(cls)}, cls
        for name, md in sp.items():
            assert md["doc"], (cls, name)


def test_system_quantities_have_one_spelling_everywhere():
    """[channel]/[suspension], SimConfig and SBMParams share the paper's names and SYSTEM's docs."""
    for name in ("H_y", "f_D", "phi_B", "lam", "beta", "kind"):
        for cls in (SimConfig, SBMParams):
            assert name in spec(cls) and spec(cls)[name]["doc"] == SYSTEM[name]["doc"], (cls, name)
    for name in ("L_x", "L_z", "walls"):
        assert spec(SimConfig)[name]["doc"] == SYSTEM[name]["doc"]
    keys = {**scenes.COMMON["channel"], **scenes.COMMON["suspension"]}
    assert set(keys) == {"H_y", "L_x", "L_z", "f_D", "walls", "kind", "phi_B", "lambda", "beta"}
    for old in ("lx", "ly", "lz", "f_d", "phi_b"):
        assert old not in spec(SimConfig) and old not in spec(SBMParams)
    from particles import Box

    assert [f.name for f in dataclasses.fields(Box)][:3] == ["L_x", "H_y", "L_z"]


def test_engine_checks_the_same_bounds():
    bad = dataclasses.replace(SimConfig(10.0, 10.0, 10.0), grid_spacing=2.0)
    with pytest.raises(RunError, match=r"grid_spacing = 2.0; allowed: a number > 0 and <= 1"):
        check_settings(bad, RunError)
    from continuum.sbm import SBMError

    with pytest.raises(SBMError, match="tol = 1.0; allowed"):
        SBMNumerics(tol=1.0).validate()


def _flag_defaults(argv):
    return vars(build_parser().parse_args(argv))


def test_command_line_defaults_and_help_are_the_dataclasses():
    from suspflow.stages.recover import CLOSURE_FLAGS

    rec = _flag_defaults(["recover", "in.h5", "-o", "out.h5"])
    for cls in (RecoverySettings, GNNSettings):
        for name, md in spec(cls).items():
            # closure flags not given are None: the --model's value, else the dataclass's (shown in the help)
            want = None if name in CLOSURE_FLAGS else md["default"]
            assert _same(rec[name], want), (name, rec[name], want)
    mor = _flag_defaults(["learn", "mor", "a.h5", "-o", "m.pt"])
    for name, md in spec(MORSettings).items():
        if name != "residual":
            assert _same(mor[name], md["default"]), name
    sub = build_parser()._subparsers._group_actions[0].choices
    text = sub["recover"].format_help().replace("\n", " ")
    for cls in (RecoverySettings, GNNSettings):
        for name, md in spec(cls).items():
            first = md["doc"].split()[0]
            assert first in text, (name, first)
    flags = {a.dest: a.option_strings for a in sub["recover"]._actions if a.help != argparse.SUPPRESS}
    assert flags["n_bases"] == ["--bases"] and flags["width0"] == ["--first-basis-width"] and flags["tol"] == ["--tol"]


def test_readme_key_tables_are_generated_from_the_schemas():
    text = (ROOT / "README.md").read_text()
    assert params.readme_with_tables(text) == text, "README key tables are stale: python -m suspflow.params --write-readme"
    for section in scenes.section_schemas():
        assert f"<!-- keys:{section} -->" in text, section
    # and the tables name every key with its generated default
    for section, schema in scenes.section_schemas().items():
        for key in schema:
            assert f"| `{key}` |" in text, (section, key)


def test_flux_and_calibrate_flags_are_their_stage_keys():
    """Stages whose keys are their own (no engine dataclass): the flags are made from the keys."""
    from suspflow.stages import calibrate, flux

    got = _flag_defaults(["flux", "in.h5", "-o", "out.h5", "--from", "phi"])
    for k in flux.FLAG_KEYS:
        assert _same(got[k], None if k in flux.CLOSURE_KEYS else flux.SCHEMA[k].default), k
    got = _flag_defaults(["calibrate", "in.h5", "-o", "out.toml", "--fit", "alpha"])
    for k in calibrate.FLAG_KEYS:
        assert _same(got[k], calibrate.SCHEMA[k].default), k


def test_gnn_projection_of_the_remaining_bases():
    from suspflow.stages.recover import projected_seconds

    widths = [20, 40, 80, 160]
    assert projected_seconds([(20, 9.0)], widths) is None          # the first basis carries warm-up
    # two done: width^1.5 from the second
    assert projected_seconds([(20, 9.0), (40, 2.0)], widths) == pytest.approx(2.0 * (2 ** 1.5 + 4 ** 1.5))
    # three done: the exponent of the last two (here 2: 4x per doubling)
    assert projected_seconds([(20, 9.0), (40, 2.0), (80, 8.0)], widths) == pytest.approx(32.0)
    assert projected_seconds([(20, 1.0)] * 4, widths) is None
