"""`suspflow plot`: plot profile fields at several strains."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from ._common import UsageError, load, out_path

NAME = "plot"
RANK = 130
HELP = "plot profile fields at several strains"
DESCRIPTION = (
    'Plot profile fields at several strains, optionally against a reference file.')


def add_arguments(s):
    s.add_argument("input", help="profiles (.h5)")
    s.add_argument("-o", "--output", required=True, help="figure (.png)")
    s.add_argument("--fields", default="phi,sigma22",
                   help="fields, comma-separated (default phi,sigma22); FIELD=REF compares FIELD (solid) with the "
                        "reference's field REF (dashed) and draws FIELD - REF under it, e.g. "
                        "sigma22_recovered=sigma22 with --reference truth.h5, or "
                        "sigma22_recovered=sigma22_reference within a file that `recover --reference` wrote (no --reference here)")
    s.add_argument("--species", help="species, comma-separated (default: all present)")
    s.add_argument("--strains", default="5", help="strains shown: a count, 1 to 50 (default 5), or values g1,g2,... "
                   "(the nearest strains of the data, labelled with their values)")
    s.add_argument("--reference", help="second profiles file drawn dashed (each FIELD against its FIELD, or REF of "
                   "FIELD=REF), with an error panel per field")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")


def run(args):

    from ..plots import plot_comparison, plot_profiles, same_quantity, split_name

    out = out_path(args.output, (".png",), inputs=(args.input, args.reference))
    prof = load(args.input)
    strains = _strains_flag(args.strains, prof.gamma)
    pairs = _plot_fields(args.fields)
    fields = [f for f, _ in pairs]
    species = [s.strip() for s in args.species.split(",")] if args.species else None
    for sp in species or prof.species:
        if sp not in prof.species:
            raise UsageError(f"--species {sp}: allowed: {', '.join(prof.species)}")
    chosen = species or prof.species
    present = sorted({n for sp in chosen for n in prof.fields.get(sp, {})})
    for f in fields:
        if f not in present:
            raise UsageError(f"--fields {args.fields}: {f!r} is not in {args.input}; allowed: fields from "
                             f"{', '.join(present)}")
    if not args.reference and not any(r for _, r in pairs):
        plot_profiles(prof, fields, out, species=species, strains=strains)
        print(f"wrote {out}")
        return 0
    # compared: FIELD with the reference's FIELD, FIELD=OTHER with OTHER (of the input itself without --reference)
    reference = load(args.reference) if args.reference else prof
    where = f"the reference {args.reference}" if args.reference else args.input
    compared = []
    for f, r in pairs:
        r = r or (f if args.reference else None)
        if r is not None and not same_quantity(f, r):
            raise UsageError(f"--fields {args.fields}: {f}={r} pairs {split_name(f)[0]} with {split_name(r)[0]}; "
                             f"allowed: a reference field of the same quantity (e.g. {split_name(f)[0]})")
        for sp in chosen:
            if r is not None and prof.has(f, sp) and sp not in reference.species:
                raise UsageError(f"--fields {args.fields}: {where} has no species {sp}; allowed: --species from "
                                 f"{', '.join(s for s in reference.species if s in prof.species) or 'none'}")
            if r is not None and prof.has(f, sp) and not reference.has(r, sp):
                have = sorted(reference.fields.get(sp, {}))
                raise UsageError(f"--fields {args.fields}: {r!r} is not in {where}"
                                 + (f" for species {sp}" if len(chosen) > 1 else "")
                                 + f"; allowed: fields from {', '.join(have) or 'none'}")
        compared.append((f, r))
    plot_comparison(prof, reference, compared, out, species=species, strains=strains,
                    labels=(Path(args.input).name, Path(args.reference).name) if args.reference else None)
    print(f"wrote {out}")
    return 0


def _strains_flag(text, gamma):
    """--strains: a count (1 to 50, spread evenly) or comma-separated strain values inside the data's range."""
    text = str(text).strip()
    if "," not in text:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is not None:
            if not 1 <= n <= 50:
                raise UsageError(f"--strains {text}: allowed: a count from 1 to 50 or strain values g1,g2,...")
            return n
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    lo, hi = float(np.min(gamma)), float(np.max(gamma))
    if not values or len(values) > 50 or not all(np.isfinite(v) and lo <= v <= hi for v in values):
        raise UsageError(f"--strains {text}: allowed: a count from 1 to 50 or strain values in [{lo:g}, {hi:g}]")
    return values


def _plot_fields(text):
    """--fields of ``plot``: [(field, reference field or None)] from FIELD or FIELD=REFERENCE_FIELD items."""
    pairs = []
    for item in text.split(","):
        name, eq, ref = (v.strip() for v in item.partition("="))
        if not name or (eq and not ref) or "=" in ref:
            raise UsageError(f"--fields {text}: {item.strip()!r}: allowed: FIELD or FIELD=REFERENCE_FIELD, "
                             "comma-separated")
        pairs.append((name, ref if eq else None))
    return pairs
