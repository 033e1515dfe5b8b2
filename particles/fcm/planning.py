"""FFTW planning of the Stokes solver (deterministic plans, wisdom files), the
round-off provenance of a run, and the up-front cost estimate of a run
(:func:`estimate_cost`: particles, steps, wall time).

Why this module exists (docs/fcm_dynamics.md, "Reproducibility"): ``FFTW_MEASURE``
chooses among algorithms by timing them, so two processes planning the same
transform may pick different algorithms, whose results differ in the last bits
(measured: 1.6e-13 in the positions after 0.6 strain of the small channel, growing
chaotically in a dense suspension). Everything else in a step is a fixed sequence of
floating-point operations for a given machine, library versions and thread count
(the Numba kernels have no cross-thread reductions: 1 and 2 threads give bitwise
equal trajectories), so fixing the plans fixes the trajectory.

Planners of the [particles] stage (``SimConfig.planner``):

- ``"wisdom"`` (default): ``FFTW_MEASURE`` plans shared through the machine's wisdom
  files, one per Stokes grid and FFTW thread count (:func:`machine_wisdom_path`). The
  first run on a machine that needs a grid measures its plans and stores them; every
  later run imports them, so separate runs plan and round identically. Planning holds a
  lock on the file, so runs started together do not measure concurrently. One file per
  grid keeps the grids independent (FFTW would otherwise reuse sub-plans measured for
  another grid) and makes the digest of a run's plans a property of its grid.
- ``"estimate"``: ``FFTW_ESTIMATE``: no timing, no file; the same plans in every
  process (also across machines with the same FFTW build and CPU features), but the
  transforms are slower (benchmarks/results/fcm_dynamics.md).
- ``"measure"``: ``FFTW_MEASURE`` planned afresh by the run (the behaviour before the
  planner key existed): separate runs differ in round-off.

With either measured planner the run keeps its plans in ``DIR/fftw_wisdom.pkl`` and a
resumed run imports them, whatever the machine file says by then. Planning always
happens on a process wisdom that holds only the intended wisdom
(:func:`isolated_wisdom`): FFTW otherwise reuses any plan of the same transform made
earlier in the process (an ``FFTW_ESTIMATE`` request is answered with an earlier
``FFTW_MEASURE`` plan).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import platform
import sys
from importlib import metadata
from pathlib import Path

from continuum.files import atomic_path, locked

PLANNERS = ("wisdom", "estimate", "measure")
#: FFTW planner flag of each planner.
FFTW_FLAGS = {"wisdom": "FFTW_MEASURE", "estimate": "FFTW_ESTIMATE", "measure": "FFTW_MEASURE"}
#: Environment variable naming the machine wisdom directory (overrides the cache location).
WISDOM_ENV = "SUSPFLOW_FFTW_WISDOM"
#: Packages whose versions determine the round-off of a trajectory.
VERSIONED = ("numpy", "scipy", "pyfftw", "numba", "llvmlite", "h5py", "torch")
THREAD_ENV = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# --------------------------------------------------------------------------- wisdom

@contextlib.contextmanager
def isolated_wisdom(initial=None):
    """Plan inside this context on a process wisdom holding only ``initial``.

    ``initial``: wisdom as returned by ``pyfftw.export_wisdom()`` (or None: empty). On
    exit the yielded dict's ``"wisdom"`` is the wisdom the plans left (``initial`` plus
    what was planned), and the process wisdom from before is restored.
    """
    import pyfftw

    saved = pyfftw.export_wisdom()
    out = {"wisdom": None}
    pyfftw.forget_wisdom()
    try:
        if initial is not None:
            pyfftw.import_wisdom(initial)
        yield out
        out["wisdom"] = pyfftw.export_wisdom()
    finally:
        pyfftw.forget_wisdom()
        pyfftw.import_wisdom(saved)


def _safe(text):
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(text))


def machine_wisdom_dir() -> Path:
    """Directory of the wisdom files that planner "wisdom" shares between runs on this
    machine: ``$SUSPFLOW_FFTW_WISDOM`` if set, else
    ``$XDG_CACHE_HOME/suspflow/fftw-wisdom-<host>-fftw<version>`` (``~/.cache`` by default)."""
    env = os.environ.get(WISDOM_ENV)
    if env:
        return Path(env).expanduser()
    import pyfftw

    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "suspflow" / f"fftw-wisdom-{_safe(platform.node() or 'host')}-fftw{pyfftw.fftw_version}"


def machine_wisdom_path(key) -> Path:
    """The machine wisdom file of the FFTW problems named ``key`` (``Mobility.plan_key``)."""
    return machine_wisdom_dir() / f"{_safe(key)}.pkl"


#: Largest wisdom file read (FFTW's wisdom of a run's few plans is a few kB).
WISDOM_MAX_BYTES = 16 * 2**20


class _DataUnpickler(pickle.Unpickler):
    """Unpickles plain data only (tuples, bytes): a file naming any class or function, as one
    crafted to run code on loading would, is refused instead of executed."""

    def find_class(self, module, name):
        raise pickle.UnpicklingError(f"it names {module}.{name}; only a tuple of bytes is allowed")


def read_wisdom(path):
    """Wisdom stored in ``path`` (a pickled ``pyfftw.export_wisdom()``: a tuple of bytes), None if
    absent; a RunError (one line) for anything else, nothing of the file executed."""
    from ..errors import RunError

    path = Path(path)
    if not path.exists():
        return None
    allowed = ("allowed: the wisdom file a run wrote (a pickled tuple of FFTW wisdom bytes), or none "
               "(remove it to plan afresh)")
    try:
        size = path.stat().st_size
        if not path.is_file() or size > WISDOM_MAX_BYTES:
            raise RunError(f"{path}: not an FFTW wisdom file ({'not a file' if not path.is_file() else f'{size} bytes'}); "
                           f"{allowed}, at most {WISDOM_MAX_BYTES} bytes")
        import io

        wisdom = _DataUnpickler(io.BytesIO(path.read_bytes())).load()
    except RunError:
        raise
    except Exception as exc:
        raise RunError(f"{path}: not an FFTW wisdom file ({type(exc).__name__}: {exc}); {allowed}") from None
    if not (isinstance(wisdom, tuple) and all(isinstance(w, bytes) for w in wisdom)):
        raise RunError(f"{path}: not an FFTW wisdom file (a {type(wisdom).__name__}); {allowed}")
    return wisdom


def write_wisdom(path, wisdom):
    """Store wisdom through ``continuum.files.atomic_path`` (fresh temporary beside ``path``, then rename)."""
    data = pickle.dumps(tuple(wisdom))
    with atomic_path(path, size=len(data)) as tmp:
        with open(tmp, "xb") as fh:
            fh.write(data)


def wisdom_digest(wisdom) -> str | None:
    """sha256 of the wisdom's entries (identifies the plans a run used). FFTW exports
    the same entries in an order that varies between processes, so they are sorted."""
    if wisdom is None:
        return None
    return hashlib.sha256(b"\0".join(b"\n".join(sorted(bytes(w).splitlines())) for w in wisdom)).hexdigest()


@contextlib.contextmanager
def file_lock(path):
    """Exclusive lock on ``path + '.lock'`` (``continuum.files.locked``: POSIX flock, waiting for it)."""
    with locked(str(path) + ".lock", wait=True):
        yield


def plan(planner, build, run_wisdom=None, key="default"):
    """Build the mobility with the plans ``planner`` asks for; returns (mobility, info).

    ``build(flag)`` constructs the mobility with FFTW planner flag ``flag``; ``key`` names
    its FFTW problems (``Mobility.plan_key``: the machine wisdom file of planner "wisdom").
    ``run_wisdom``: the run's own wisdom file (``DIR/fftw_wisdom.pkl``); if it exists
    (a resumed run) the measured planners import it and nothing else; otherwise it is
    written with the plans used. ``info`` (for the provenance): planner, flag, the
    wisdom source and the digest of the plans.
    """
    if planner not in PLANNERS:
        raise ValueError(f"planner {planner!r}: allowed {', '.join(PLANNERS)}")
    flag = FFTW_FLAGS[planner]
    info = {"planner": planner, "fftw_flag": flag}
    if planner == "estimate":
        mobility = build(flag)          # StokesSolver isolates ESTIMATE plans itself
        info["wisdom_source"] = None
        return mobility, info
    run_wisdom = None if run_wisdom is None else Path(run_wisdom)
    if run_wisdom is not None and run_wisdom.exists():
        own = read_wisdom(run_wisdom)
        with isolated_wisdom(own) as w:
            mobility = build(flag)
        info["wisdom_source"] = str(run_wisdom)
        info["wisdom_source_had_plans"] = wisdom_digest(w["wisdom"]) == wisdom_digest(own)
        if not info["wisdom_source_had_plans"]:
            # e.g. resumed with another FFTW thread count: keep the new plans for later resumes
            write_wisdom(run_wisdom, w["wisdom"])
    elif planner == "wisdom":
        shared = machine_wisdom_path(key)
        with file_lock(shared):
            try:
                before = read_wisdom(shared)
            except ValueError:            # unreadable: measure anew and replace it
                before = None
            with isolated_wisdom(before) as w:
                mobility = build(flag)
            had_plans = wisdom_digest(w["wisdom"]) == wisdom_digest(before)
            if not had_plans:
                write_wisdom(shared, w["wisdom"])
        info["wisdom_source"] = str(shared)
        info["wisdom_source_had_plans"] = had_plans
    else:
        with isolated_wisdom(None) as w:
            mobility = build(flag)
        info["wisdom_source"] = None
    if run_wisdom is not None and not run_wisdom.exists():
        write_wisdom(run_wisdom, w["wisdom"])
    info["wisdom_sha256"] = wisdom_digest(w["wisdom"])
    return mobility, info


# --------------------------------------------------------------------------- provenance

def package_versions(names=VERSIONED):
    """Installed versions (importlib.metadata; nothing is imported), None if absent."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _cpu_model():
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def roundoff_provenance(mobility=None, plan_info=None):
    """What determines the round-off of a trajectory: library versions, FFTW build,
    thread counts, planner and plans, backend, machine (JSON-serialisable dict)."""
    prov = {"versions": package_versions(), "python": platform.python_version()}
    try:
        import pyfftw

        prov["fftw"] = pyfftw.fftw_version
        prov["fftw_simd_alignment"] = int(pyfftw.simd_alignment)
    except ImportError:  # pragma: no cover
        prov["fftw"] = None
    threads = {key.lower(): os.environ.get(key) for key in THREAD_ENV}
    threads["cpu_count"] = os.cpu_count()
    stokes = getattr(mobility, "stokes", None)
    if "numba" in sys.modules:
        import numba

        threads["numba_config"] = int(numba.config.NUMBA_NUM_THREADS)
        # the kernels' thread count: the mobility sets min(its threads, configured) per solve
        own = getattr(mobility, "threads", None) if stokes is not None else None
        threads["numba"] = int(min(own, numba.config.NUMBA_NUM_THREADS) if own else numba.get_num_threads())
    if stokes is not None:
        threads["mobility"] = int(getattr(mobility, "threads", 0) or 0)
        threads["fftw"] = int(stokes.fft_threads)
    prov["threads"] = threads
    if stokes is not None:
        g = stokes.grid
        prov["backend"] = "cpu: numba kernels + pyfftw (FFTW)"
        prov["grid"] = [int(g.nx), int(g.nyp), int(g.nz)]
    elif getattr(mobility, "backend", None) == "torch":
        from ..backends.torch_device import device_description

        g = mobility.grid
        dev = mobility._torch.device
        name, threads["torch"] = device_description(dev, _cpu_model())
        prov["backend"] = f"torch on {dev} ({name}), {mobility.precision}"
        prov["grid"] = [int(g.nx), int(g.nyp), int(g.nz)]
    elif mobility is not None:
        prov["backend"] = f"{type(mobility).__module__}.{type(mobility).__qualname__}"
    prov.update(plan_info or {})
    prov["machine"] = {"node": platform.node(), "machine": platform.machine(), "cpu": _cpu_model(),
                       "platform": platform.platform()}
    return prov


#: Provenance entries that must agree for a resumed run to continue bitwise.
ROUNDOFF_KEYS = ("versions", "fftw", "threads", "backend", "planner", "grid", "wisdom_sha256")


def roundoff_differences(a, b):
    """Keys of ROUNDOFF_KEYS (and machine cpu) in which two provenance dicts differ."""
    diff = [k for k in ROUNDOFF_KEYS if a.get(k) != b.get(k)]
    if (a.get("machine") or {}).get("cpu") != (b.get("machine") or {}).get("cpu"):
        diff.append("cpu")
    return diff


# --------------------------------------------------------------------------- cost of a run

#: Measured throughput of the stresslet FCM step (particle-steps per second, one thread): N = 382,
#: phi_B = 0.4, gap H_y = 40a in a 10a x 10a box, grid spacing a/3, IMEX contacts, this project's
#: 2-core development machine, 2026-12-24.
STRESSLET_RATE = 2.3e4
RATE_MEASURED = ("2.3e4 particle-steps/s measured with stresslets on one thread at N = 382 "
                 "(gap 40a, 10a x 10a box, grid a/3, 2026-12-24)")
#: Cost of a step relative to the stresslet step: monopoles (no stresslets) about 2x faster,
#: lubrication about 4-5x slower (4.5 taken).
RELATIVE_COST = {"monopoles": 0.5, "stresslets": 1.0, "lubrication": 4.5}
#: Stokes grid points per particle of the measurement (10 x 40 x 10 a^3 at (a/3)^3 a point, 382 particles).
GRID_PER_PARTICLE = 10.0 * 40.0 * 10.0 * 27.0 / 382.0


def relative_viscosity(phi, effects):
    """mu_r of the suspension the FCM model carries: 1 without stresslets (monopoles leave the flow
    rate unchanged), else 1 + 2.5 phi + 5.2 phi^2 (benchmarks/results/stress_balance.md: the
    stresslet FCM channel's mu_r is within 1.5% of it at phi_B = 0.05; at phi_B = 0.4 it gives
    U_z 1.36 against the developed paper run's 1.28)."""
    if "stresslets" not in effects and "lubrication" not in effects:
        return 1.0
    return 1.0 + 2.5 * phi + 5.2 * phi * phi


def expected_bulk_velocity(config):
    """U_z ~ f_D H_y^2 / (12 mu mu_r(phi_B)) [a_L / time], the channel's mean velocity (None without walls)."""
    if not config.walls or config.f_D <= 0:
        return None
    return config.f_D * config.H_y ** 2 / (12.0 * relative_viscosity(config.phi_B, config.effects))


class CostEstimate:
    """Up-front cost of an FCM run: particles, steps and wall time (seconds) on one thread.

    The strain grows by dt U_z / h per step (h = H_y / 2), so reaching ``strain`` takes
    strain h / (dt U_z) steps; the wall time is particle-steps / (STRESSLET_RATE / RELATIVE_COST),
    scaled up where the grid holds more points per particle than the measurement. An estimate:
    the step cost of a random start is higher than of a developed state, and the machine's load
    changes it by 2-3x; the run's progress bar measures the real rate."""

    def __init__(self, particles, steps, strain, bulk_velocity, mu_r, rate, model, dt, h, grid_per_particle,
                 step_limited=False):
        self.particles, self.steps, self.strain, self.step_limited = particles, steps, strain, step_limited
        self.bulk_velocity, self.mu_r, self.rate, self.model = bulk_velocity, mu_r, rate, model
        self.dt, self.h, self.grid_per_particle = dt, h, grid_per_particle

    @property
    def seconds(self):
        return None if self.steps is None else self.particles * self.steps / self.rate

    def lines(self):
        """Two lines: the numbers, and what the wall time is estimated from."""
        u = self.bulk_velocity
        flow = (f" (dt {self.dt:g}, expected bulk velocity U_z ~ f_D H_y^2 / 12 mu_r = {u:.3g} with mu_r "
                f"{self.mu_r:.3g})" if u is not None else " (no walls: the strain rate is not set by f_D)")
        if self.steps is None:
            how = "steps unknown" + flow
        elif self.step_limited:
            reach = f"; strain about {self.steps * self.dt * u / self.h:.3g}" if u is not None else ""
            how = f"{_g(self.steps)} steps (the step limit{reach})" + flow
        else:
            how = f"about {_g(self.steps)} steps to strain {self.strain:g}" + flow
        first = f"cost estimate: N = {self.particles} particles, {how}"
        if self.seconds is not None:
            when = format_seconds(self.seconds)
            first += f", wall time {'' if when.startswith('under') else 'about '}{when} on one thread"
        grid = (f", scaled for {self.grid_per_particle:.0f} grid points per particle against {GRID_PER_PARTICLE:.0f}"
                if self.grid_per_particle > 1.1 * GRID_PER_PARTICLE else "")
        basis = (f"  an estimate, not a measurement: {_g(self.rate)} particle-steps/s for {self.model}{grid}, from "
                 f"{RATE_MEASURED}; monopoles run about 2x faster, lubrication about 4-5x slower; the run's progress "
                 "bar shows its real rate")
        return [first, basis]


def _g(x):
    """2.21e6 rather than 2.21e+06; whole numbers below 1e5 as they are."""
    if float(x).is_integer() and abs(x) < 1e5:
        return str(int(x))
    t = f"{x:.3g}"
    return t.replace("e+0", "e").replace("e+", "e")


def format_seconds(s):
    """'40 s', '12 min', '3.1 h', '7.6 days (182 h)'."""
    for unit, size in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= 2 * size:
            v = s / size
            text = f"{v:.2g} {unit}" if v < 10 else f"{v:.0f} {unit}"
            return text + (f" ({s / 3600:.0f} h)" if size >= 86400 else "")
    return f"{s:.0f} s" if s >= 1 else "under 1 s"


def estimate_cost(config, steps=None, strain=None, particles=None):
    """CostEstimate of running ``config`` (a SimConfig) from its start to ``strain`` (default
    config.strain) or ``steps`` steps, whichever comes first. ``particles``: the count if known
    (default: the random start's composition)."""
    import math

    if particles is None:
        from ..motion.initial import composition

        particles = composition(config.L_x, config.H_y, config.L_z, config.phi_B, config.kind,
                                config.lam, config.beta).n
    strain = config.strain if strain is None else float(strain)
    u = expected_bulk_velocity(config)
    mu_r = relative_viscosity(config.phi_B, config.effects)
    n_steps = None if u is None else int(math.ceil(strain * config.half_height / (config.dt * u)))
    limited = steps is not None and (n_steps is None or int(steps) < n_steps)
    if limited:
        n_steps = int(steps)
    model = ("lubrication" if "lubrication" in config.effects else
             "stresslets" if "stresslets" in config.effects else "monopoles")
    rate = STRESSLET_RATE / RELATIVE_COST[model]
    grid = (config.L_x * config.H_y * config.L_z) / config.grid_spacing ** 3 / max(particles, 1)
    if grid > 1.1 * GRID_PER_PARTICLE:  # a finer grid (e.g. small spheres): the FFTs grow with it
        rate *= GRID_PER_PARTICLE / grid
    return CostEstimate(int(particles), n_steps, strain, u, mu_r, rate, model, config.dt, config.half_height, grid,
                        limited)
