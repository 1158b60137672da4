"""Run voltage controllers on env observations, so a baseline is validated exactly like an RL policy.

A *policy* here is any callable ``observation -> action`` with an optional ``reset()``. The adapters
decode the env's observation with the env's own inverse (the same normalization the env used),
call the controller in physical units, and encode its voltage as the env's action.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from rl_hil.envs.motor import DCMotorDQNEnv, DCMotorTrackingEnv, decode_tracking_observation
from rl_hil.envs.qube import QubeSwingUpEnv, qube_state_from_observation


class StateVoltageController(Protocol):
    def reset(self) -> None: ...
    def voltage(self, state: np.ndarray) -> float: ...


class SpeedVoltageController(Protocol):
    def reset(self) -> None: ...
    def voltage(self, speed: float, reference: float) -> float: ...


class QubePolicy:
    """A QUBE state controller as an ``obs -> action`` policy of :class:`QubeSwingUpEnv`."""

    def __init__(self, controller: StateVoltageController, env: QubeSwingUpEnv):
        self.controller = controller
        self.env = env

    def reset(self) -> None:
        self.controller.reset()

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        state = qube_state_from_observation(observation, self.env.config.observation)
        return self.env.action_from_voltage(self.controller.voltage(state))


class MotorPolicy:
    """A speed controller as an ``obs -> action`` policy of either motor env."""

    def __init__(self, controller: SpeedVoltageController, env: DCMotorDQNEnv | DCMotorTrackingEnv):
        self.controller = controller
        self.env = env

    def reset(self) -> None:
        self.controller.reset()

    def __call__(self, observation: np.ndarray) -> Any:
        if isinstance(self.env, DCMotorDQNEnv):
            error, speed = float(observation[0]), float(observation[1])
            reference = error + speed
        else:
            signals = decode_tracking_observation(observation, self.env.config.observation)
            speed, reference = signals["speed"], signals["reference"]
        return self.env.action_from_voltage(self.controller.voltage(speed, reference))
