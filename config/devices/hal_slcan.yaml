# Host side: a HAL device (rl_hil.hal.device.DeviceConfig) on a USB-CAN adapter speaking slcan,
# e.g. the virtual QUBE's pseudo-terminal. Replace channel with the adapter's port.
backend: can
# voltage_limit_v: left out, the wire protocol's limit (rl_hil.wire.protocol.VOLTAGE_LIMIT_V)
read_timeout_s: 0.05
max_sample_age_s: 0.05
velocity_window_s: 0.01
raise_on_fault: true
can:
  interface: slcan
  channel: /dev/ttyACM0
  bitrate: 1000000
  options: {sleep_after_open: 0, timeout: 0.001}   # see rl_hil.hal.slcan_host.SLCAN_BUS_KWARGS
