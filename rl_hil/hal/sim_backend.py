"""``sim`` backend: the virtual QUBE in this process, on a simulated clock (fast, deterministic).

Every command and sample still crosses the wire codec, so checksums, counters and fault injection
behave as over a bus; only the transport and the wall clock are gone. Each ``read`` advances the
device by ``step_s`` (default: one 10 ms control period) of simulated time and returns the newest
sample; a test of an hour of control runs in seconds.
"""

from __future__ import annotations

from rl_hil.board.virtual_qube import VirtualQube, VirtualQubeConfig
from rl_hil.config.checks import ConfigError, from_mapping
from rl_hil.hal.device import Device, DeviceConfig
from rl_hil.hal.sample import DeviceSample


class SimDevice(Device):
    def __init__(self, config: DeviceConfig):
        super().__init__(config)
        options = dict(config.sim)
        self.step_s = float(options.pop("step_s", 0.01))
        if not self.step_s > 0:
            raise ConfigError(f"DeviceConfig.sim.step_s must be > 0, got {self.step_s!r}")
        self._device_config = from_mapping(VirtualQubeConfig, options)  # bad options fail here, not at open
        self.device: VirtualQube | None = None
        self.clock_s = 0.0

    def _clock(self) -> float:
        return self.clock_s

    def _open_backend(self) -> None:
        self.device = VirtualQube(self._device_config)
        self.clock_s = 0.0

    def _close_backend(self) -> None:
        pass  # the model stays inspectable after close (tests read its final voltage)

    def _send(self, arbitration_id: int, data: bytes) -> None:
        assert self.device is not None
        self.device.receive(arbitration_id, data, self.clock_s)

    def _receive(self, deadline: float) -> DeviceSample | None:
        assert self.device is not None
        self.clock_s += self.step_s
        newest = None
        for arbitration_id, data in self.device.advance(self.clock_s):
            # The simulated clock stands in for the host clock, so sample ages are exact.
            sample = self._feed(arbitration_id, data, self.clock_s)
            if sample is not None:
                newest = sample
        return newest
