"""Memory of the continuum's work, estimated from sizes alone (before anything is allocated), and the
one check of an estimate against this machine's memory.

Every estimate is an upper bound in bytes. The recovery's constants are fitted to the peak resident
memory of `suspflow recover` (one species) at meshes 256^2 to 1024^2 (Q1: 2.2 kB per unknown and
element together; Q2: 1.77 kB per unknown + 0.46 kB per element; linear in the mesh, the large
systems use preconditioned CG) with a safety factor of 1.5, plus the interpreter and libraries.
"""

from __future__ import annotations

import os

#: FE recovery bytes per unknown (per species coupled) and per element (matrix, assembly
#: temporaries, the solver's work arrays), and the interpreter with its libraries.
BYTES_FE_DOF = 2700
BYTES_FE_ELEMENT = 700
BYTES_BASE = 200 * 2**20
#: Balance-model output fields per species and output point (phi, flux, u_z, six stresses,
#: pressure, shear rate, ...).
SBM_FIELDS = 16


def machine_memory():
    """Physical memory of this machine in bytes (or of its cgroup, when that is smaller)."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for name in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(name) as fh:
                v = fh.read().strip()
        except OSError:
            continue
        if v.isdigit():
            total = min(total, int(v))
    return total


def memory_problem(need, what, allowed, have=None):
    """The one-line reason when ``need`` bytes (``what``: how they come about) exceed this machine's
    memory (``have``, default :func:`machine_memory`), naming what is ``allowed``; None when they fit."""
    have = machine_memory() if have is None else have
    if need > have:
        return (f"would need about {need / 2**30:.3g} GiB ({what}), more than this machine's "
                f"{have / 2**30:.3g} GiB; allowed: {allowed}")
    return None


def profiles_bytes(ny, ngamma, n_fields):
    """Bytes of profiles in memory: the grid and ``n_fields`` float64 fields of ny x ngamma."""
    return 8 * (ny + ngamma + n_fields * ny * ngamma)


def sbm_bytes(n_out, ny_out, n_y, order, n_species):
    """Bytes of a balance-model run: its output fields at ``n_out`` strains x ``ny_out`` points and the
    states (two per species on the order-``order`` mesh of ``n_y`` elements) kept per output strain."""
    return 8 * n_out * (SBM_FIELDS * n_species * ny_out + 2 * n_species * (order * n_y + 1) * 2)


def fe_recovery_bytes(mesh, order, n_species=1):
    """(bytes, unknowns) of the FE recovery on a (my, mgamma) mesh of Q``order`` elements, species coupled."""
    my, mg = mesh
    dofs = n_species * (order * my + 1) * (order * mg + 1)
    return BYTES_BASE + n_species * (dofs * BYTES_FE_DOF + my * mg * BYTES_FE_ELEMENT), dofs
