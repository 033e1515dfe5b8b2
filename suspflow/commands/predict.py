"""`suspflow predict`: apply a learned operator to profiles (writes sigma22_predicted)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from ._common import UsageError, load, out_path

NAME = "predict"
RANK = 100
HELP = "apply a learned operator to profiles (writes sigma22_predicted)"
DESCRIPTION = (
    'Apply a learned operator (.pt from `suspflow learn`) to profiles with u_z; writes them with '
    'sigma22_predicted added.')


def add_arguments(s):
    s.add_argument("model", help="model file (.pt) from `suspflow learn`")
    s.add_argument("input", help="profiles (.h5) with u_z")
    s.add_argument("-o", "--output", required=True, help="output profiles (.h5)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress or notes (this command shows none; its "
                   "summary stays): accepted like every command's -q")


def run(args):
    from continuum.profiles import Profiles
    from inverse.mor import MORModel

    out = out_path(args.output, (".h5", ".hdf5"), inputs=(args.input, args.model))
    if not Path(args.model).is_file():
        raise UsageError(f"{args.model}: no such model file")
    model = MORModel.load(args.model)
    prof = load(args.input)
    y, gamma, iy, pred = model.predict_profiles(prof, name=args.input)
    ig = np.isin(prof.gamma, gamma)
    fields = {sp: {n: a[np.ix_(iy, ig)] for n, a in fs.items()} for sp, fs in prof.fields.items()}
    lines = []
    for sp, arr in pred.items():
        fields.setdefault(sp, {})["sigma22_predicted"] = arr
        if "sigma22" in fields[sp]:
            e = float(np.sqrt(np.mean((arr - fields[sp]["sigma22"]) ** 2)) / model.sigma_w)
            lines.append(f"{sp}: RMSE against the data's sigma22 {e:.4f} sigma_w")
    from ..phi_route import slice_strain_attrs

    attrs = slice_strain_attrs(prof.attrs, prof.gamma.size, ig)
    attrs["prediction"] = {"model": str(args.model), "method": "mor", "species": list(model.species)}
    Profiles(y, gamma, fields, attrs).save(out)
    for line in lines:
        print(line)
    print(f"sigma22_predicted for {', '.join(model.species)} on {y.size} y x {gamma.size} strains; wrote {out}")
    return 0
