"""Can anything swing the real-style board up? Classical controllers on the virtual QUBE's boards.

    python bench/swingup_feasibility.py [--seeds 3] [--search 300] [--json PATH]

Issue 6 asks a fine-tuned policy to recover 80 % of its simulation performance on the real-style
board (courseware plant, arm Coulomb friction, 0.3 V dead zone, encoder noise, 20 ms delay). This
bench asks whether any controller we can write does, and why not:

1. **Per effect**: the energy swing-up with LQR catch (:class:`rl_hil.control.qube_baselines.EnergySwingUp`,
   courseware tuning) on the courseware board, plain and with each real-style effect alone and all
   together; and the same controller **compensated** with the board's exact effects: the state
   predicted through the transport delay with the commands in flight, the dead zone inverted, the
   friction fed forward (an upper bound of what knowing the rig buys).
2. **Search**: random gain sets of the compensated controller on the real-style board (energy
   gain, acceleration limit, energy target, arm centring, travel guard, braking).
3. **Voltage authority**: the plain courseware board with the controller's voltage limited below
   12 V — the dead zone (0.3 V) and the friction (2 mN·m ≈ 0.4 V at the courseware's 5 mN·m/V)
   each take about that much off the ±12 V the swing-up needs.

Per run: 10 s from hanging (±0.05 rad/s noise as the lockstep loop's starts), through the HAL's sim
device (HAL velocity estimates, encoder quantization, the board's own timing). Metrics: upright
fraction (|wrap α| < 10°), first upright time, and the largest swing reached (degrees from hanging).
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._harness import REPO, machine_info, machine_line, write_json
from rl_hil.board.virtual_qube import RealStyleConfig, VirtualQubeConfig
from rl_hil.control.qube_baselines import COURSEWARE_SWINGUP, EnergySwingUp
from rl_hil.hal.device import DeviceConfig, create_device
from rl_hil.plants.actuator import coulomb_friction_volts, dead_zone
from rl_hil.plants.qube import profile, rk4_step, wrap_angle
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V

RATE_HZ = 100.0
EPISODE_S = 10.0
UPRIGHT_RAD = math.radians(10.0)
REAL_STYLE = {"coulomb_friction_nm": 0.002, "dead_zone_v": 0.3, "encoder_noise_counts": 0.5, "transport_delay_s": 0.02}
NO_EFFECTS = {key: 0.0 for key in REAL_STYLE}


class Compensated:
    """An inner state-feedback controller given the board's exact effects: it sees the state
    predicted ``delay`` ahead with the commands in flight (courseware model, 1 ms RK4), and its
    voltage gets the friction fed forward and the dead zone inverted."""

    def __init__(self, inner, params, effects: dict, voltage_limit_v: float = VOLTAGE_LIMIT_V) -> None:
        self.inner, self.k = inner, params.constants()
        self.dead_zone_v, self.friction_nm = effects["dead_zone_v"], effects["coulomb_friction_nm"]
        self.delay_periods = round(effects["transport_delay_s"] * RATE_HZ)
        self.limit = voltage_limit_v
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self.in_flight = [0.0] * self.delay_periods

    def voltage(self, state: np.ndarray) -> float:
        x = tuple(float(s) for s in state)
        for command in self.in_flight:
            for _ in range(10):
                volts = dead_zone(command, self.dead_zone_v)
                volts -= coulomb_friction_volts(x[2], self.friction_nm, self.k.torque_per_volt)
                x = rk4_step(*x, volts, 1e-3, self.k)
        volts = self.inner.voltage(np.array(x))
        volts += coulomb_friction_volts(x[2], self.friction_nm, self.k.torque_per_volt)
        if abs(volts) > 1e-9:
            volts += math.copysign(self.dead_zone_v, volts)
        volts = float(np.clip(volts, -self.limit, self.limit))
        if self.delay_periods:
            self.in_flight = self.in_flight[1:] + [volts]
        return volts


class Limited:
    """The inner controller with its voltage clipped to ±``limit`` V."""

    def __init__(self, inner, limit: float) -> None:
        self.inner, self.limit = inner, limit

    def reset(self) -> None:
        self.inner.reset()

    def voltage(self, state: np.ndarray) -> float:
        return float(np.clip(self.inner.voltage(state), -self.limit, self.limit))


def board(effects: dict) -> VirtualQubeConfig:
    return VirtualQubeConfig(real_style=RealStyleConfig(enabled=True, profile="courseware", **effects))


def run(config: VirtualQubeConfig, controller, seed: int) -> dict:
    """One 10 s episode from hanging: upright fraction, first upright time [s], largest swing [deg]."""
    rng = np.random.default_rng(seed)
    start = (0.05 * rng.uniform(-1, 1), math.pi + 0.05 * rng.uniform(-1, 1), 0.0, 0.0)
    episode = dataclasses.replace(config, state_rate_hz=RATE_HZ, initial_state=start, seed=seed)
    device = create_device(
        DeviceConfig(
            backend="sim", voltage_limit_v=episode.voltage_limit_v, sim={**dataclasses.asdict(episode), "step_s": 0.01}
        )
    )
    controller.reset()
    upright, first, swing = 0, None, 0.0
    steps = round(EPISODE_S * RATE_HZ)
    device.open()
    try:
        device.enable()
        for k in range(steps):
            sample = device.read()
            state = np.array(
                [
                    sample.arm_angle_rad,
                    sample.pendulum_angle_rad,
                    sample.arm_velocity_rad_s,
                    sample.pendulum_velocity_rad_s,
                ]
            )
            from_upright = abs(float(wrap_angle(state[1])))
            swing = max(swing, math.pi - from_upright)
            if from_upright < UPRIGHT_RAD:
                upright += 1
                first = k / RATE_HZ if first is None else first
            device.write_voltage(float(np.clip(controller.voltage(state), -VOLTAGE_LIMIT_V, VOLTAGE_LIMIT_V)))
    finally:
        device.close()
    return {"upright_fraction": upright / steps, "first_upright_s": first, "max_swing_deg": math.degrees(swing)}


def row(controller: str, where: str, config: VirtualQubeConfig, make, seeds: int) -> dict:
    runs = [run(config, make(), seed) for seed in range(seeds)]
    firsts = [r["first_upright_s"] for r in runs if r["first_upright_s"] is not None]
    return {
        "controller": controller,
        "board": where,
        "upright_fraction": float(np.mean([r["upright_fraction"] for r in runs])),
        "reached_upright": len(firsts),
        "runs": len(runs),
        "first_upright_s": float(np.median(firsts)) if firsts else None,
        "max_swing_deg": float(max(r["max_swing_deg"] for r in runs)),
    }


def random_gains(rng: np.random.Generator):
    return dataclasses.replace(
        COURSEWARE_SWINGUP,
        energy_gain=float(10 ** rng.uniform(3.5, 5.5)),
        acceleration_limit_rad_s2=float(10 ** rng.uniform(2.0, 3.5)),
        energy_target_fraction=float(rng.uniform(0.0, 3.0)),
        arm_kp=float(rng.uniform(0.0, 40.0)),
        arm_kd=float(rng.uniform(0.0, 4.0)),
        arm_guard_rad=math.radians(float(rng.uniform(90.0, 148.0))),
        arm_braking_rad_s2=float(rng.uniform(30.0, 200.0)),
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3, help="episodes per row")
    parser.add_argument("--search", type=int, default=300, help="random gain sets tried on the real-style board")
    parser.add_argument("--json", type=Path, default=REPO / "out" / "bench_swingup_feasibility.json")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.search < 0:
        parser.error("--seeds must be >= 1 and --search >= 0")
    info = machine_info(numpy=np.__version__)
    print(machine_line("swingup_feasibility", info))
    started = time.perf_counter()
    cw = profile("courseware")
    rows = []
    boards = {
        "courseware, no effects": NO_EFFECTS,
        "+ friction 2 mN·m": {**NO_EFFECTS, "coulomb_friction_nm": 0.002},
        "+ dead zone 0.3 V": {**NO_EFFECTS, "dead_zone_v": 0.3},
        "+ encoder noise 0.5 counts": {**NO_EFFECTS, "encoder_noise_counts": 0.5},
        "+ delay 20 ms": {**NO_EFFECTS, "transport_delay_s": 0.02},
        "real-style (all)": REAL_STYLE,
    }
    for name, effects in boards.items():
        rows.append(row("energy swing-up", name, board(effects), lambda: EnergySwingUp(cw), args.seeds))
        rows.append(
            row(
                "compensated",
                name,
                board(effects),
                lambda effects=effects: Compensated(EnergySwingUp(cw), cw, effects),
                args.seeds,
            )
        )
    for limit in (VOLTAGE_LIMIT_V - cut for cut in (0.0, 0.1, 0.2, 0.3, 0.6)):
        rows.append(
            row(
                f"energy swing-up limited to ±{limit:g} V",
                "courseware, no effects",
                board(NO_EFFECTS),
                lambda limit=limit: Limited(EnergySwingUp(cw), limit),
                args.seeds,
            )
        )
    rng = np.random.default_rng(0)
    search = []
    for _ in range(args.search):
        gains = random_gains(rng)
        result = run(board(REAL_STYLE), Compensated(EnergySwingUp(cw, gains), cw, REAL_STYLE), seed=0)
        search.append({**result, "gains": dataclasses.asdict(gains)})
    wall = time.perf_counter() - started

    print("| controller | board | upright fraction | reached upright | first upright [s] | largest swing [deg] |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        first = "never" if r["first_upright_s"] is None else f"{r['first_upright_s']:.2f}"
        print(
            f"| {r['controller']} | {r['board']} | {r['upright_fraction']:.2f} | {r['reached_upright']}/{r['runs']} | {first} "
            f"| {r['max_swing_deg']:.0f} |"
        )
    if search:
        best = max(search, key=lambda s: s["max_swing_deg"])
        reached = sum(s["first_upright_s"] is not None for s in search)
        print(
            f"search: {len(search)} random gain sets of the compensated energy swing-up on the real-style board: "
            f"{reached} reached upright; largest swing {best['max_swing_deg']:.0f} deg from hanging"
        )
    print(f"wall time {wall:.0f} s")
    write_json(args.json, {"machine": info, "rows": rows, "search": search, "wall_s": wall, "seeds": args.seeds})
    return 0


if __name__ == "__main__":
    sys.exit(main())
