"""Actuator effects a real rig has and the plant models leave out: a voltage dead zone and arm Coulomb friction.

The virtual board's real-style profile (:mod:`rl_hil.board.virtual_qube`) applies them, and plant
identification (:mod:`rl_hil.sim2real.identification`) fits them with the same two functions, so the model
fitted to a rig's logs is the model the board simulates.

Both take a Python float (the board's scalar fast path; it returns a float) or a numpy array (a
batch of windows; anything else, e.g. an int or a numpy scalar, takes this path and returns an
array) and do the same arithmetic on either.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

FRICTION_SMOOTHING_RAD_S = 0.05
"""Coulomb friction is smoothed as tanh(θ̇ / this) instead of sign(θ̇), so the ODE stays smooth [rad/s]."""


def dead_zone(volts: Any, dead_zone_v: Any) -> Any:
    """The voltage that acts: 0 for |V| ≤ ``dead_zone_v``, else V reduced by it toward 0 [V].

    With arrays, ``dead_zone_v`` may be an array too (one per element, broadcast); 0 leaves V as it is.
    """
    if isinstance(volts, float):
        if dead_zone_v <= 0.0:
            return volts
        return 0.0 if abs(volts) <= dead_zone_v else volts - math.copysign(dead_zone_v, volts)
    zone = np.maximum(dead_zone_v, 0.0)  # a negative zone does nothing, as in the scalar path
    return np.where(np.abs(volts) <= zone, 0.0, volts - np.copysign(zone, volts))


def coulomb_friction_volts(theta_dot: Any, friction_nm: Any, torque_per_volt: Any) -> Any:
    """Arm Coulomb friction as the voltage it cancels [V]: F_c / (n K_t / R_m) · tanh(θ̇ / 0.05 rad/s).

    Subtract it from the applied voltage: the motor torque is ``torque_per_volt · V`` (see
    :class:`rl_hil.plants.qube.QubeConstants`), so this voltage makes the torque F_c, opposing θ̇.
    """
    if isinstance(theta_dot, float):
        return friction_nm / torque_per_volt * math.tanh(theta_dot / FRICTION_SMOOTHING_RAD_S)
    return friction_nm / torque_per_volt * np.tanh(theta_dot / FRICTION_SMOOTHING_RAD_S)
