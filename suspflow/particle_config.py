"""The FCM run settings (particles.motion.dynamics.SimConfig) of a scene: its [channel], [suspension] and
[particles] sections, as the [particles] stage, an ensemble's members and the cost estimate use them."""

from __future__ import annotations

from continuum.settings import spec
from particles.motion.dynamics import SimConfig

#: Keys of SimConfig that come from [channel] and [suspension], not from [particles].
SYSTEM_FIELDS = ("L_x", "H_y", "L_z", "walls", "f_D", "kind", "phi_B", "lam", "beta")
RUN_FIELDS = tuple(f for f in spec(SimConfig) if f not in SYSTEM_FIELDS)


def config_from_scene(scene):
    """The SimConfig of a validated scene."""
    ch, sus, p = scene.channel, scene.suspension, scene["particles"]
    bi = sus["kind"] == "bidisperse"
    return SimConfig(
        L_x=float(ch["L_x"]), H_y=float(ch["H_y"]), L_z=float(ch["L_z"]), walls=bool(ch["walls"]),
        f_D=float(ch["f_D"]), kind=sus["kind"], phi_B=float(sus["phi_B"]),
        lam=float(sus["lambda"]) if bi else 1.0, beta=float(sus["beta"]) if bi else 0.0,
        **{k: (tuple(p[k]) if k == "effects" else p[k]) for k in RUN_FIELDS})
